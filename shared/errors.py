"""The ARAMIS error tree.

Every failure the platform reports is one of these classes, so that a service
can map it to one HTTP status (``status_code``) or one rejected-command reason
(``code``) without knowing where it came from. Adapters translate library
errors at the edge (``raise CommsTimeout(...) from exc``); pure code never
raises framework exceptions.

::

    AramisError
    ├── InvalidInput                  bad value from a caller (422)
    │   ├── InvalidPose               not a finite rigid transform
    │   ├── ConfigError               a configuration file or field is wrong
    │   ├── InvalidPath               a request path the frontend will not forward (400)
    │   └── BodyTooLarge              a request body over its route's limit (413)
    ├── NotFound                      unknown id or name (404)
    ├── StateConflict                 not allowed in the current state (409)
    ├── KinematicsError               a pose the mechanism cannot take (422)
    │   ├── Unreachable               outside the workspace of the chain
    │   ├── JointLimitViolation       reachable, but only beyond a joint limit
    │   └── Singular                  too close to a singular configuration
    ├── CollisionDetected             the motion would make two bodies touch (409)
    ├── PlanningError                 (422)
    │   └── Infeasible                no trajectory satisfies the constraints
    ├── DemonstrationRejected         a demonstration does not fit its task (422)
    ├── HardwareError                 a device misbehaved (503)
    │   ├── CommsTimeout              a device or the bus stopped answering
    │   └── DeviceFault               a device reported an alarm
    └── UpstreamError                 a service behind the frontend failed to answer (502)
        └── UpstreamTimeout           it did not answer in time (504)
"""

from __future__ import annotations

from typing import Any, ClassVar


class AramisError(Exception):
    """Base of every error the platform raises on purpose.

    ``field`` names the input at fault (an argument, a config key, a JSON
    path) so that a client can point at it; ``details`` carries anything a
    client may want to show (joint index, measured value, limit).
    """

    status_code: ClassVar[int] = 500
    code: ClassVar[str] = "error"

    def __init__(self, message: str, *, field: str | None = None, **details: Any) -> None:
        super().__init__(message)
        self.message = message
        self.field = field
        self.details = details

    def to_dict(self) -> dict[str, Any]:
        """The JSON body an API returns for this error."""
        body: dict[str, Any] = {"error": self.code, "message": self.message}
        if self.field is not None:
            body["field"] = self.field
        if self.details:
            body["details"] = {k: _jsonable(v) for k, v in self.details.items()}
        return body


def _jsonable(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return str(value)


class InvalidInput(AramisError, ValueError):
    status_code = 422
    code = "invalid_input"


class InvalidPose(InvalidInput):
    code = "invalid_pose"


class ConfigError(InvalidInput):
    code = "config_error"


class InvalidPath(InvalidInput):
    status_code = 400
    code = "invalid_path"


class BodyTooLarge(InvalidInput):
    status_code = 413
    code = "body_too_large"


class NotFound(AramisError, LookupError):
    status_code = 404
    code = "not_found"


class StateConflict(AramisError):
    status_code = 409
    code = "state_conflict"


class KinematicsError(AramisError):
    status_code = 422
    code = "kinematics_error"


class Unreachable(KinematicsError):
    code = "unreachable"


class JointLimitViolation(KinematicsError):
    code = "joint_limit"


class Singular(KinematicsError):
    code = "singular"


class CollisionDetected(AramisError):
    status_code = 409
    code = "collision"


class PlanningError(AramisError):
    status_code = 422
    code = "planning_error"


class Infeasible(PlanningError):
    code = "infeasible"


class DemonstrationRejected(AramisError):
    status_code = 422
    code = "demonstration_rejected"


class HardwareError(AramisError):
    status_code = 503
    code = "hardware_error"


class CommsTimeout(HardwareError):
    code = "comms_timeout"


class DeviceFault(HardwareError):
    code = "device_fault"


class UpstreamError(AramisError):
    status_code = 502
    code = "upstream_error"


class UpstreamTimeout(UpstreamError):
    status_code = 504
    code = "upstream_timeout"
