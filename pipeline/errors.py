"""The project's exceptions: one base, specific subclasses with messages that name the thing."""


class AircapError(ValueError):
    """Base of every error aircap raises on purpose."""


class ParamsError(AircapError):
    """params.yaml (or a command-line override) is missing a key or holds a bad value."""


class ModelError(AircapError):
    """The physical model was given inconsistent inputs or failed to integrate."""


class InputFileError(AircapError):
    """An input log breaks the rig-log contract. Always names the file and the problem."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class SchemaError(AircapError):
    """A table does not have the columns, dtypes or values the schema requires."""


class AnalysisError(AircapError):
    """An analysis step cannot produce a meaningful result from the data it was given."""
