"""``vispose project place --points`` warns about depth and saves the label uncertainty (#27 items 3-4)."""

from __future__ import annotations

import numpy as np
from test_project_uncertainty import POINTS

from vispose.transforms import invert_T, make_T, rotvec_to_matrix, transform_points


def test_cli_place_one_frame_warns_about_depth_and_the_project_keeps_the_sigma(tmp_path):
    """``project place --points`` with 4 clicks in one frame: per-click residuals of about a
    pixel, and a warning naming the depth sigma and a frame to pin it; the sigma is saved with
    the object and dropped by any later move (undo brings it back)."""
    import subprocess
    import sys

    from gui_fixtures import make_sequence

    from vispose.gui.commands import SetPose
    from vispose.project import load_project, save_project

    seq = make_sequence(tmp_path, n_frames=4, size=(320, 256))
    rng = np.random.default_rng(2)
    truth = make_T(rotvec_to_matrix([0.2, 0.1, -0.4]), [0.0, 0.01, -0.02])
    uv = seq.camera.project(transform_points(invert_T(seq.world_T_cam[0]) @ truth, POINTS[:4]))
    uv = uv + rng.normal(scale=0.7, size=uv.shape)
    rows = ["image,u,v,x_obj,y_obj,z_obj"] + [
        f"000000.png,{u:.4f},{v:.4f},{','.join(f'{c:g}' for c in p)}" for (u, v), p in zip(uv, POINTS[:4], strict=True)
    ]
    clicks = tmp_path / "clicks.csv"
    clicks.write_text("\n".join(rows) + "\n")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vispose",
            "project",
            "place",
            str(seq.project),
            "--object",
            "1",
            "--points",
            str(clicks),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "label uncertainty: 1-sigma" in r.stdout and "warning: depth is weakly held" in r.stdout, r.stdout
    assert "along the viewing ray of 000000.png" in r.stdout and "click the same points in 000003.png" in r.stdout
    project = load_project(seq.project, verify="skip")
    unc = project.instance(1).uncertainty
    assert unc is not None and unc.source == "clicks" and unc.depth_weak and unc.frame == "000000.png"
    save_project(project, tmp_path / "again.vispose.json")
    again = load_project(tmp_path / "again.vispose.json", verify="skip")
    assert again.instance(1) == project.instance(1)  # the sigma survives a save and a load
    before = np.array(project.instance(1).world_T_obj)
    moved = before.copy()
    moved[0, 3] += 0.01
    cmd = SetPose(1, before, moved)
    cmd.apply(project)
    assert project.instance(1).uncertainty is None  # a hand move: no longer known
    cmd.revert(project)
    assert project.instance(1).uncertainty is unc


def test_cli_add_from_points_in_one_frame_warns_too(tmp_path):
    """``project place --model NAME --points`` (a new object from clicks) warns and saves the sigma as well."""
    import subprocess
    import sys

    from gui_fixtures import make_sequence

    from vispose.project import load_project

    seq = make_sequence(tmp_path, n_frames=4, size=(320, 256))
    model = load_project(seq.project, verify="skip").instance(1).model
    truth = make_T(rotvec_to_matrix([0.1, -0.2, 0.3]), [0.01, 0.0, -0.01])
    uv = seq.camera.project(transform_points(invert_T(seq.world_T_cam[2]) @ truth, POINTS[:5]))
    uv = uv + np.random.default_rng(3).normal(scale=0.5, size=uv.shape)
    rows = ["image,u,v,x_obj,y_obj,z_obj"] + [
        f"000002.png,{u:.4f},{v:.4f},{','.join(f'{c:g}' for c in p)}" for (u, v), p in zip(uv, POINTS[:5], strict=True)
    ]
    clicks = tmp_path / "clicks.csv"
    clicks.write_text("\n".join(rows) + "\n")
    cmd = [
        sys.executable,
        "-m",
        "vispose",
        "project",
        "place",
        str(seq.project),
        "--model",
        model,
        "--points",
        str(clicks),
    ]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "warning: depth is weakly held" in r.stdout and "along the viewing ray of 000002.png" in r.stdout, r.stdout
    project = load_project(seq.project, verify="skip")
    new = project.sorted_instances()[-1]
    assert new.id != 1 and new.uncertainty is not None and new.uncertainty.depth_weak
