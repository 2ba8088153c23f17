"""The GUI's Place from points warns about depth (#27 item 4)."""

from __future__ import annotations

import numpy as np
from gui_fixtures import make_sequence

from vispose.gui.actions import Actions
from vispose.gui.session import open_session


def test_place_from_points_in_one_frame_warns_about_depth(tmp_path, capsys):
    """The GUI's Place from points (#27 item 4): four clicks in one frame fit to about a pixel
    and say that the depth is loose, with its sigma along the ray and a frame to pin it; the
    pose's uncertainty goes with it into the project (one undo step takes both back)."""
    from vispose.transforms import invert_T, transform_points

    seq = make_sequence(tmp_path, n_frames=4, size=(320, 256))
    session = open_session(seq.project)
    app = Actions(session)
    try:
        sel = app.state.selected
        truth = np.array(app.project.instance(sel).world_T_obj)
        before = app.project.instance(sel).uncertainty
        pts = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.0, 0.05, 0.0], [0.02, 0.03, -0.02]])
        uv = seq.camera.project(transform_points(invert_T(seq.world_T_cam[1]) @ truth, pts))
        uv = uv + np.random.default_rng(4).normal(scale=0.5, size=uv.shape)
        app.goto(1)
        app.start_click_placement()
        for p, q in zip(pts, uv, strict=True):
            app.pick_model_point(p)
            app.pick_image_point(q)
        res = app.place_from_clicks()
        assert res is not None and float(np.nanmax(res)) < 2.0
        place = app.state.place
        assert place is not None and place.depth_warning.startswith("depth is weakly held")
        assert (
            "along the viewing ray of 000001.png" in place.depth_warning
            and "click the same points in" in place.depth_warning
        )
        unc = app.project.instance(sel).uncertainty
        assert unc is not None and unc.source == "clicks" and unc.depth_weak
        assert "depth is weakly held" in app.state.status
        # the same rule as `vispose project place` (one function): the same sigma and warning
        from vispose.cli.project_sigma import click_sigma
        from vispose.project.placing import solve_from_clicks

        poses = session.inputs.poses_by_name()
        fit = solve_from_clicks(seq.camera, place.clicks, poses, initial_world_T_obj=truth)
        cli = click_sigma(session.inputs, app.project.instance(sel).model, fit, poses)
        assert np.allclose(cli.cov, unc.cov, rtol=1e-9, atol=0.0) and cli.frame == unc.frame
        assert f"warning: {place.depth_warning}" in capsys.readouterr().out
        app.undo()
        assert app.project.instance(sel).uncertainty is before
    finally:
        session.close()
