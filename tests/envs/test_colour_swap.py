"""experiments/playtable_colour_swap.py: one variant's furniture in another's colours, as built scenes."""

import sys
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).parents[2] / "experiments"))
import playtable_colour_swap as swap  # noqa: E402

from seer_jax.envs import scene  # noqa: E402


def _geom_rgb(m, name):
    return m.geom_rgba[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)][:3]


def _body_xy(m, name):
    return m.body_pos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)][:2]


def test_positions_of_the_layout_and_colours_of_the_other(monkeypatch):
    monkeypatch.setattr(scene, "VARIANTS", dict(scene.VARIANTS))
    name = swap.swapped("D", "A")
    assert name == "DcolA" and scene.get_variant(name).name == name
    d, a = scene.get_variant("D"), scene.get_variant("A")
    m, m_d, m_a = scene.build_model(name), scene.build_model("D"), scene.build_model("A")
    for body in ("button", "switch", "drawer", "slider"):
        np.testing.assert_allclose(_body_xy(m, body), _body_xy(m_d, body), atol=1e-6)
    assert not np.allclose(_body_xy(m_a, "button"), _body_xy(m_d, "button"))
    np.testing.assert_allclose(_geom_rgb(m, "desk"), a.desk_rgb, atol=1e-6)
    np.testing.assert_allclose(_geom_rgb(m, "drawer_handle"), a.handle_rgb, atol=1e-6)
    assert not np.allclose(_geom_rgb(m_d, "desk"), a.desk_rgb)
    # the swapped scene keeps the model structure every layout shares, so it runs the one compiled environment
    assert (m.nq, m.nv, m.ngeom, m.nbody) == (m_d.nq, m_d.nv, m_d.ngeom, m_d.nbody)
    assert (d.button_xy, d.cabinet_x) == (scene.get_variant(name).button_xy, scene.get_variant(name).cabinet_x)
