"""The paper's model of a cylinder driving an inertial load, exhausting to the atmosphere or
through non-return valves into a reservoir (equations 1-9, Table 1), as a virtual rig."""
