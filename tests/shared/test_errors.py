from shared import errors


def test_error_tree_maps_to_http_status() -> None:
    assert errors.InvalidPose("x").status_code == 422
    assert errors.NotFound("x").status_code == 404
    assert errors.StateConflict("x").status_code == 409
    assert errors.CollisionDetected("x").status_code == 409
    assert errors.CommsTimeout("x").status_code == 503
    assert issubclass(errors.CommsTimeout, errors.HardwareError)
    assert issubclass(errors.Infeasible, errors.PlanningError)
    assert issubclass(errors.JointLimitViolation, errors.KinematicsError)


def test_error_body_names_the_field_and_details() -> None:
    import numpy as np

    e = errors.JointLimitViolation("J2 out of range", field="T_R_F", joint=2, value=np.float64(2.5), q=np.zeros(2))
    body = e.to_dict()
    assert body == {
        "error": "joint_limit",
        "message": "J2 out of range",
        "field": "T_R_F",
        "details": {"joint": 2, "value": 2.5, "q": [0.0, 0.0]},
    }
