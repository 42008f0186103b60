"""The simulated job driven through the real ur_rtde client and the fake UR controller."""

from __future__ import annotations

from pathlib import Path

import pytest
from rich.console import Console

from cell.compose import load_config, parse_config
from cell.job import start_job
from mocks.rig import SimRig
from mocks.sim_cell import home_flange_pose
from mocks.ur_controller import controller_args, launch

pytestmark = pytest.mark.slow
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "fake-ur-cell.toml"


def test_the_job_over_ur_rtde_ties_the_whole_mat_once(tmp_path: Path, ideal_world_calibrated: Path) -> None:
    rig = SimRig()
    args = controller_args(T_base_flange=home_flange_pose(rig), reach_mm=rig.reach_mm, shoulder_mm=rig.shoulder_mm)
    with launch(time_scale=20.0, extra_args=args) as fake:
        # The example configuration describes the simulated mat's site, as a UR arm's cell must; the world is
        # the ideal one, whose wizard calibration the fixture has made.
        example = load_config(EXAMPLE).model_dump(mode="json")
        config = parse_config({**example, "arm": {**example["arm"], "host": fake.host},
                               "sim": {**example.get("sim", {}), "errors": "ideal"}})
        result = start_job(config, tmp_path / "run", rrd_path=None, console=Console(quiet=True))
    s = result.summary
    assert result.fault is None and s.state == "done"
    assert s.ties_done == s.crossings_true and (s.ties_missed, s.double_ties, s.ties_off_crossing) == (0, 0, 0)
    assert s.tie_error_mm_max is not None and s.tie_error_mm_max <= 2.0
