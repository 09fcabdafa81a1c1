"""Pure analysis on arrays and tables: kinematics, strokes, stick-slip, fits, knee, validation."""
