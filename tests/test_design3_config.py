"""Design 3 configs: the two thesis cases load; bad input gets one clear sentence."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from formation_jax.cases import scenario_from_text
from formation_jax.config import ConfigError

pytestmark = pytest.mark.unit  # no solve (tests/conftest.py)

BASE = Path("configs/design3_case1.toml").read_text()
CASE2 = Path("configs/design3_case2.toml").read_text()
# D3-1 with Kvaerno5 and a root finder (the configs use Rodas5P, which has none)
KVAERNO = BASE.replace('solver = "Rodas5P"\n', 'solver = "Kvaerno5"\nroot_finder = "Newton"\n')
assert KVAERNO != BASE


def edit(text, key, value, section="gains"):
    """Replace `key = ...` inside [section] of a config text."""
    lines, out, cur = text.splitlines(), [], None
    done = False
    for line in lines:
        m = re.match(r"^\[+([^\]]+)\]+", line)
        if m:
            cur = m.group(1)
        if not done and cur == section and re.match(rf"^{key}\s*=", line):
            line = f"{key} = {value}"
            done = True
        out.append(line)
    assert done, (key, section)
    return "\n".join(out) + "\n"


def test_cases_load():
    sc = scenario_from_text(BASE)
    assert sc.design_name == "design3" and sc.case == "D3-1"
    assert sc.settings.solver == "Rodas5P"
    assert set(sc.y0) == {"eta", "nu", "theta", "zeta", "omega_zeta"}
    np.testing.assert_allclose(sc.y0["zeta"], [-700, 180, -np.pi])
    sc2 = scenario_from_text(CASE2)
    assert sc2.design.relative_heading and sc2.y0["psi_c"].shape == (3, 3)
    assert float(sc2.design.jump_times[0]) == 500.0


@pytest.mark.parametrize(
    "key,value,section,fragment",
    [
        ("Delta", "0.0", "gains", "gains.Delta"),
        ("Delta", "-5", "gains", "must be positive"),
        ("mu_zeta", "0", "gains", "gains.mu_zeta"),
        ("mu_theta", "-1e-2", "gains", "gains.mu_theta"),
        ("rho", "0", "gains", "gains.rho"),
        ("k_zeta3", "0", "gains", "gains.k_zeta3"),
        ("A_zeta", "[[1e3, 2e3, 0], [0, 1e3, 0], [0, 0, 1e3]]", "gains", "gains.A_zeta"),
        ("A_zeta", "[1e3, -1, 1e3]", "gains", "positive definite"),
        ("A1", "[-1e-3, 1e-3, -25e-3]", "gains", "Hurwitz"),
        ("P1", "[2e3, -2e3, 150e3]", "gains", "gains.P1"),
        ("K_d", "[5e4, 0, 60e4]", "gains", "gains.K_d"),
        ("L", "[1, -1, 1000]", "gains", "gains.L"),
        ("sigma1", '{ kind = "exp", rate = 0.2, floor = 0.1 }', "gains", "3.148b"),
        ("U_d", "0.0", "speed", "Assumption 6"),
        ("root_finder", '"Broyden"', "simulation", "root_finder"),
    ],
)
def test_bad_input(key, value, section, fragment):
    with pytest.raises(ConfigError) as e:
        scenario_from_text(edit(KVAERNO if key == "root_finder" else BASE, key, value, section))
    msg = str(e.value)
    assert fragment in msg, msg
    assert "\n" not in msg


def test_path_violating_assumption7():
    text = BASE.replace(
        'kind = "sine"        # x = 100 + 100 sin(2 pi theta / 800), y = 100 + theta\namplitude = 100.0\nwavelength = 800.0\noffset = [100.0, 100.0]',
        'kind = "line"\nstart = [0.0, 0.0]\ndirection = [0.0, 0.0]',
    )
    assert 'kind = "line"' in text
    with pytest.raises(ConfigError, match="direction"):
        scenario_from_text(text)
    text = edit(BASE, "wavelength", "0.0", "path")
    with pytest.raises(ConfigError, match="path.wavelength"):
        scenario_from_text(text)


def test_relative_heading_rejects_given_headings():
    text = CASE2.replace("l = [[-130, 0, 0], [0, 0, 0], [-65, 0, 0]]", "l = [[-130, 0, 0.3], [0, 0, 0], [-65, 0, 0]]")
    with pytest.raises(ConfigError, match="3.188"):
        scenario_from_text(text)
    with pytest.raises(ConfigError, match="omega_l"):
        scenario_from_text(edit(CASE2, "omega_l", "0", "formation"))
    text = BASE.replace('l = [[0, 80, 0], [0, 0, 0], [0, -80, 0]]  # transversal line; vessel 2 at the FRP zeta',
                        'l = [[0, 80, 0], [0, 0, 0], [0, -80, 0]]\nomega_l = 100.0')
    with pytest.raises(ConfigError, match="relative_heading"):
        scenario_from_text(text)


def test_root_finder_knob():
    sc = scenario_from_text(edit(KVAERNO, "root_finder", '"VeryChord"', "simulation"))
    assert sc.settings.root_finder == "VeryChord"
    assert sc.settings.make_solver().root_finder.__class__.__name__ == "VeryChord"
