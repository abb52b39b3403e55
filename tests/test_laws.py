"""The open law set (softpneu.laws): the paper's laws through it, a law from a file everywhere, bad laws refused."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from lawsupport import BAD, write

from softpneu import laws
from softpneu.batch import simulate_batch
from softpneu.controllers import CONTROLLERS, Controller, ControllerError, controller_names
from softpneu.params import preset
from softpneu.simulate import simulate


@pytest.fixture(scope="module")
def law_file(tmp_path_factory):
    path = write(tmp_path_factory.mktemp("laws"))
    laws.load_file(path)
    return path


def test_the_paper_laws_are_laws_of_the_registry():
    assert {"idapbc", "backstepping", "pid", "smc", "regulator", "openloop"} <= set(controller_names())
    for (name, plant), spec in CONTROLLERS.items():
        if spec.law.origin.get("module", "").startswith("softpneu."):
            assert spec.law.name == name and plant in spec.law.plants
            assert laws.get(name, plant) is spec.law
    assert laws.get("idapbc", "planar") is not laws.get("idapbc", "spatial")  # (16) and (63)


def test_an_unknown_law_is_an_error_not_another_law():
    with pytest.raises(ControllerError, match="unknown controller 'nope'"):
        Controller("nope")
    with pytest.raises(ControllerError, match="planar plant only"):
        Controller("backstepping", "spatial")


def test_a_law_from_a_file_reaches_its_setpoint_and_names_its_file(law_file):
    res = simulate(preset("paper-sim"), Controller("pi_theta"), (0.5, 0.0), 6.0)
    assert res.status == "completed" and res.channels[-1] == "integral"
    theta = res.data[:, res.channels.index("theta")]
    assert abs(theta[-1] - 0.5) < 0.03 and np.abs(theta[-500:] - theta[-1]).max() < 5e-3  # within 1.7 deg
    src = laws.law_provenance("pi_theta", "planar")
    assert src == {"law": "pi_theta", "file": str(law_file.resolve()),
                   "sha256": hashlib.sha256(law_file.read_bytes()).hexdigest()}
    assert CONTROLLERS[("pi_theta", "planar")].as_dict()["source"]["file"] == str(law_file.resolve())


def test_loading_the_same_file_again_changes_nothing(law_file):
    before = laws.get("pi_theta", "planar")
    assert laws.load_file(law_file) == [before] and laws.get("pi_theta", "planar") is before


def test_a_file_law_in_a_batch_equals_its_single_runs(law_file):
    p = preset("paper-sim")
    b = simulate_batch(p, "pi_theta", "planar", None, [(0.3, 0.0), (0.5, 0.0)], 1.0, decimate=1, parallel=False)
    one = simulate(p, Controller("pi_theta"), (0.5, 0.0), 1.0)
    th = b.channels.index("theta")
    np.testing.assert_array_equal(b.data[1, :, th], one.data[:, one.channels.index("theta")])


@pytest.mark.parametrize("fault", sorted(BAD))
def test_a_bad_law_is_refused_naming_the_file_and_the_field(tmp_path, fault):
    text, field = BAD[fault]
    path = write(tmp_path, text, name=f"bad_{fault}.py")
    with pytest.raises(laws.LawError) as e:
        laws.load_file(path)
    msg = str(e.value)
    assert msg.startswith(str(path.resolve())) and f": {field}: " in msg and "\n" not in msg
    assert e.value.field == field
    if fault == "numba":
        assert "undefined_name" in msg and "numba" in msg and "bad_numba.py:" in msg
    assert all(s.law.origin.get("file") != str(path.resolve()) for s in CONTROLLERS.values())  # nothing registered


def test_check_linearises_a_file_law_and_says_the_paper_conditions_do_not_apply(law_file):
    from softpneu.stability import check

    report = check("pi_theta", "planar", setpoint=(0.4, 0.0))
    assert not report.conditions and any("not a law of the paper" in n for n in report.notes)
    assert report.local is not None and report.local.stable and report.local.spectral_radius < 1.0
