"""The exception family. The CLI maps each class to its exit code; nothing else exits."""


class GcsPlannerError(Exception):
    """Base: a one-line, user-facing message. `exit_code` is what the CLI returns."""

    exit_code = 1


class MissionError(GcsPlannerError):
    """Malformed mission file, missing image, start or goal outside the map or in collision."""

    exit_code = 2


class UnreachableGoalError(GcsPlannerError):
    """Proven: no collision-free path joins start and goal (an exact search of every map cell
    over the clearance-inflated map found them in different components)."""

    exit_code = 3


class LinkError(GcsPlannerError):
    """The vehicle never answered, the link was lost, or it refused a command."""

    exit_code = 4


class FlightError(GcsPlannerError):
    """The flight could not be completed (collision, failsafe, refused mode, abort)."""

    exit_code = 5


class PlanningBudgetError(GcsPlannerError):
    """A path exists (the connectivity proof says so) but the planner found none within its
    budget; the message says which setting to raise."""

    exit_code = 6


class Interrupted(GcsPlannerError):
    """A signal stopped the command (after the flight left the vehicle safe): exit 128 + N."""

    def __init__(self, signal_number: int, message: str) -> None:
        super().__init__(message)
        self.exit_code = 128 + signal_number
