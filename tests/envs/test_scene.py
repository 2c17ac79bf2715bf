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


def test_random_layouts_are_seeded_valid_and_cover_the_named_variants():
    a, b = S.random_variant(3), S.random_variant(3)
    assert a == b and a.name == "R3" and S.get_variant("R3") == a
    layouts = [S.random_variant(i) for i in range(200)]
    assert len({(v.cabinet_x, v.drawer_dx) for v in layouts}) == 200
    for v in layouts:
        assert S.RANDOM_CABINET_X[0] <= v.cabinet_x <= S.RANDOM_CABINET_X[1]
        assert abs(v.drawer_dx) <= S.CAB_HALF_W - S.DRAWER_HALF_W  # the drawer inside the cabinet
        assert np.sign(v.button_xy[0]) == -np.sign(v.switch_xy[0])  # one on each side
        assert v.switch_xy[0] + S.SWITCH_RANGE[1] <= S.WORKSPACE_HI[0]  # the knob's travel stays reachable
    assert {np.sign(v.button_xy[0]) for v in layouts} == {-1.0, 1.0}
    for v in S.VARIANTS.values():  # the ranges hold A-D's furniture, so D is inside what R layouts vary over
        assert S.RANDOM_CABINET_X[0] <= v.cabinet_x <= S.RANDOM_CABINET_X[1]
        assert S.RANDOM_DRAWER_DX[0] <= v.drawer_dx <= S.RANDOM_DRAWER_DX[1]
        assert S.RANDOM_BUTTON_ABS_X[0] <= abs(v.button_xy[0]) <= S.RANDOM_BUTTON_ABS_X[1]
        assert S.RANDOM_SWITCH_ABS_X[0] <= abs(v.switch_xy[0]) <= S.RANDOM_SWITCH_ABS_X[1]
        assert all(S.RANDOM_Y[0] <= xy[1] <= S.RANDOM_Y[1] for xy in (v.button_xy, v.switch_xy))


def test_colourings_keep_a_layouts_furniture_and_draw_new_colours():
    base, c1, c2 = S.get_variant("R7"), S.get_variant("R7c1"), S.get_variant("R7c2")
    assert S.random_variant(7) == base and S.random_variant(7, 1) == c1 and c1.name == "R7c1"
    place = lambda v: (v.cabinet_x, v.drawer_dx, v.button_xy, v.switch_xy)  # noqa: E731
    paint = lambda v: tuple(getattr(v, f) for f in S.COLOUR_FIELDS)  # noqa: E731
    assert place(c1) == place(c2) == place(base)
    assert len({paint(base), paint(c1), paint(c2), paint(S.get_variant("R8c1"))}) == 4
    for v in (c1, c2):
        assert all(S.RANDOM_RGB[0] <= x <= S.RANDOM_RGB[1] for rgb in paint(v) for x in rgb)
    m = S.build_model("R7c1")
    assert S.Layout.of(m) == S.Layout.of(S.build_model("R7"))


def test_a_random_layout_compiles_like_the_named_ones():
    m, ref = S.build_model("R5"), S.build_model("A")
    assert (m.nq, m.nv, m.nu, m.nbody, m.ngeom) == (ref.nq, ref.nv, ref.nu, ref.nbody, ref.ngeom)
    assert S.Layout.of(m) == S.Layout.of(ref)


def test_variant_lists_expand_ranges_and_refuse_bad_names():
    assert S.expand_variants("A, B,R2-R4,A") == ["A", "B", "R2", "R3", "R4"]
    assert S.expand_variants("R2c3-R4c3,R2") == ["R2c3", "R3c3", "R4c3", "R2"]
    for bad, match in (("E", "unknown playtable variant 'E'"), ("R-1", "must look like R0-R7"),
                       ("R4-R2", "must look like R0-R7"), ("Rx", "unknown playtable variant 'Rx'"),
                       (",", "no variants"), ("R3c0", "unknown playtable variant 'R3c0'"),
                       ("R2c1-R4c2", "must look like R0-R7 or R0c1-R7c1"), ("R2c1-R4", "must look like")):
        with pytest.raises(ValueError, match=match):
            S.expand_variants(bad)
