"""The options sqpmethod is built with: its QP solver's defaults per plugin, and the user's tables
taking precedence over them."""
from __future__ import annotations

from types import SimpleNamespace

from uavtrack.ocp.backends.casadi.solvers import SqpMethodBackend


def _options(user, verbose=False):
    return SqpMethodBackend._solver_options(SimpleNamespace(verbose=verbose), dict(user))


def test_qrqp_is_the_default_qp_solver_silent_and_reporting_failures_as_statuses():
    o = _options({})
    assert o["qpsol"] == "qrqp" and o["qpsol_options"] == {"print_iter": False, "print_header": False,
                                                           "print_info": False, "error_on_fail": False}
    assert o["convexify_strategy"] == "eigen-clip" and o["max_iter_eig"] == 100000 and o["max_iter"] == 200
    assert _options({}, verbose=True)["qpsol_options"]["print_iter"] is True


def test_osqp_gets_tight_tolerances_that_the_users_osqp_table_replaces():
    o = _options({"qpsol": "osqp"})
    assert o["qpsol"] == "osqp"
    assert o["qpsol_options"]["osqp"] == {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": True}
    mine = _options({"qpsol": "osqp", "qpsol_options": {"osqp": {"eps_abs": 1e-6}}})
    assert mine["qpsol_options"]["osqp"] == {"eps_abs": 1e-6} and mine["qpsol_options"]["error_on_fail"] is False


def test_another_qp_solver_gets_only_the_failure_reporting_and_user_options_win_at_the_top_level():
    o = _options({"qpsol": "qpoases", "qpsol_options": {"printLevel": "none"}, "max_iter": 20, "tol_pr": 1e-6})
    assert o["qpsol"] == "qpoases" and o["qpsol_options"] == {"error_on_fail": False, "printLevel": "none"}
    assert o["max_iter"] == 20 and o["tol_pr"] == 1e-6 and o["tol_du"] == 1e-8
