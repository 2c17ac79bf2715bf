"""The scene: every variant compiles, the tree stays shallow, variants differ, contacts are bounded."""

import mujoco
import numpy as np
import pytest

from seer_jax.envs import scene as S


@pytest.mark.parametrize("name", sorted(S.VARIANTS))
def test_variant_compiles_with_a_shallow_tree(name):
    m = S.build_model(name)
    depth = np.zeros(m.nbody, int)
    for b in range(1, m.nbody):
        depth[b] = depth[m.body_parentid[b]] + 1
    # The gripper with its fingers is the deepest chain: world -> gripper -> finger. A 7-link arm would be 8.
    assert depth.max() == 2, f"body tree depth {depth.max()} (MJX on CPU is ~500x slower past ~6)"
    assert m.ncam == 2 and m.nmocap == 2 and m.nu == 8
    # Collision pairs are bounded for MJX by the model's custom numerics.
    names = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_NUMERIC, i): int(m.numeric_data[i]) for i in range(m.nnumeric)}
    assert names["max_contact_points"] <= 32


def test_variants_differ_in_layout_and_colour():
    vs = list(S.VARIANTS.values())
    for a in vs:
        for b in vs:
            if a is b:
                continue
            assert a.desk_rgb != b.desk_rgb
            assert (a.drawer_x, a.button_xy, a.switch_xy) != (b.drawer_x, b.button_xy, b.switch_xy)


def test_unknown_variant_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown playtable variant 'E'"):
        S.get_variant("E")


def test_layout_finds_joints_by_name():
    m = S.build_model("A")
    L = S.Layout.of(m)
    assert len(set(L.gripper_qpos)) == 6 and len(set(L.block_qpos)) == 3
    assert m.jnt_type[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "drawer")] == mujoco.mjtJoint.mjJNT_SLIDE
