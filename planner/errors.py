"""One exception family: every error the library raises on purpose is a ``PlannerError``."""


class PlannerError(Exception):
    """Root of all errors raised by ``planner``."""


class InputError(PlannerError, ValueError):
    """An argument has the wrong shape, type, or contains NaN/inf or out-of-range values."""


class RobotError(PlannerError):
    """A robot cannot be found, parsed, or is not supported."""


class ModelError(PlannerError):
    """A learned model file is missing, malformed, or belongs to another robot."""


class ProblemError(PlannerError):
    """A problem, scene or request file cannot be read or is inconsistent."""
