"""Dataset specs as TOML: the shipped ones reproduce the Python standardize functions they replaced, bit for
bit; specs round-trip through their normalized dict; every bad spec, and every spec that does not match the
data, stops with one line naming the key and the problem."""

import json
import os
import textwrap
from pathlib import Path

import numpy as np
import pytest

from data_pipelines import standardize as std
from data_pipelines.convert_calvin import convert_calvin
from data_pipelines.convert_libero import convert_libero
from data_pipelines.errors import DataError
from data_pipelines.source_tfds import TfdsSource
from data_pipelines.standardize import SpecError, spec_file
from seer_jax.envs.playtable_schema import playtable_features
from seer_jax.envs.synthetic import synthetic_episode
from data_pipelines.writer import write_rlds
import rlds_fixtures as rf

GOLDEN = Path(__file__).parent / "golden" / "shipped_specs_standardized.npz"
MY_ROBOT = Path(__file__).parents[2] / "docs" / "examples" / "my_robot.toml"


def shipped_fixtures(root: str) -> dict[str, str]:
    """spec name -> data set entry, the sets the golden file was captured on."""
    droid = rf.write_droid(os.path.join(root, "droid"), (12, 9, 15), failures=(1,))
    grip = np.array([0, 0, 1, 0, 0, -1, 0], np.float32)
    rf.write_libero_hdf5(os.path.join(root, "libero_src", "libero_10"))
    rf.write_calvin_tree(os.path.join(root, "calvin_src", "training"))
    calvin, calvin_play = convert_calvin(os.path.join(root, "calvin_src", "training"), os.path.join(root, "calvin"),
                                         progress=False)
    return {
        "droid": droid + "@droid", "droid_reference": droid + "@droid_reference",
        "bridge": write_rlds(os.path.join(root, "bridge"), "bridge_dataset", rf.bridge_features(),
                             [rf.bridge_episode(e, 6) for e in range(2)]),
        "fractal": write_rlds(os.path.join(root, "fractal"), "fractal20220817_data", rf.fractal_features(),
                              [rf.fractal_episode(0, 7, grip), rf.fractal_episode(1, 7, -grip)]),
        "taco_play": write_rlds(os.path.join(root, "taco"), "taco_play", rf.taco_features(),
                                [rf.taco_episode(0, 5), rf.taco_episode(1, 6)]),
        "libero": convert_libero(os.path.join(root, "libero_src", "libero_10"), os.path.join(root, "libero"),
                                 progress=False),
        "calvin": calvin, "calvin_play": calvin_play,
        "sim": write_rlds(os.path.join(root, "sim"), "playtable_demos", playtable_features(16),
                          [synthetic_episode(i, 9, 16, seed=3) for i in range(2)]),
    }


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    return shipped_fixtures(str(tmp_path_factory.mktemp("shipped")))


def test_shipped_specs_reproduce_the_python_standardize_functions(shipped):
    # The golden file holds what the Python standardize functions (droid.py ... sim.py, commit d6d3fa4) gave on
    # these fixtures, before they became specs/*.toml: state, action, fingers, step ids and language per episode.
    golden = np.load(GOLDEN)
    seen = set()
    for label, entry in shipped.items():
        src = TfdsSource(entry, image_size=8, images=False)
        assert src.spec.name == ("calvin" if label == "calvin_play" else label)
        for item in src.read(src.positions):
            if item.trajectory is None:
                continue
            for field in ("state", "action", "fingers", "step", "language"):
                key = f"{label}/{item.pos}/{field}"
                value = getattr(item.trajectory, field)
                if key not in golden.files:
                    assert value is None, key
                    continue
                want = golden[key]
                got = np.asarray(value, dtype=str) if field == "language" else value
                assert got.dtype == want.dtype and got.shape == want.shape, key
                np.testing.assert_array_equal(got, want, err_msg=key)
                seen.add(key)
    assert seen == set(golden.files)


def test_every_spec_round_trips_through_its_normalized_dict():
    for name, spec in std.SPECS.items():
        fields = spec.metadata()["spec"]
        assert spec_file.normalize(fields, name) == fields  # defaults filled once, idempotent
        again = std.from_fields(json.loads(json.dumps(fields)), "a checkpoint")  # a shipped spec, unchanged
        assert again.fields == spec.fields and again.fixed_scale == spec.fixed_scale
    mine = std.get_spec(str(MY_ROBOT))
    assert std.from_fields(json.loads(json.dumps(mine.metadata()["spec"])), "a checkpoint").fields == mine.fields
    # extends: droid_reference is droid with another gripper table
    ref, droid = std.SPECS["droid_reference"].fields, std.SPECS["droid"].fields
    assert ref["action"]["gripper"]["type"] == "observed_changes"
    assert {**ref, "name": "droid", "description": droid["description"], "builders": droid["builders"],
            "action": {**ref["action"], "gripper": droid["action"]["gripper"]}} == droid


def _write(tmp_path, text: str, name: str = "spec.toml") -> str:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return str(path)


def _my_robot(**replace) -> str:
    """docs/examples/my_robot.toml with lines replaced: {old line start: new line ('' drops it)}."""
    lines = MY_ROBOT.read_text().splitlines()
    for old, new in replace.items():
        hits = [i for i, line in enumerate(lines) if line.startswith(old)]
        assert hits, old
        lines[hits[0]] = new
    return "\n".join(lines) + "\n"


BAD_SPECS = [
    ({"name =": 'name = "my robot"'}, "name", "must be letters, digits"),
    ({"name =": 'name = "droid"'}, "name", "is a shipped spec's name"),
    ({"name =": ""}, "name", "missing"),
    ({"position = \"steps/observation/eef_position\"": 'postion = "steps/observation/eef_position"'},
     "state.postion", "unknown field (did you mean 'position'?)"),
    ({"rotation_format = \"quat_wxyz\"  # the driver": 'rotation_format = "quaternion"'}, "state.rotation_format",
     "'quaternion' is not one of euler_<seq>"),
    ({"position = \"steps/observation/eef_position\"": 'position = "steps/observation/eef_position[0:2]"'},
     "state.position", "selects 2 values; state.position takes 3"),
    ({"position = \"steps/observation/eef_position\"": 'position = "steps/observation/eef_position[1:]"'},
     "state.position", "a slice is [a:b] or [:b]"),
    ({"position = \"steps/observation/eef_position\"": 'position = "observation/eef_position"'},
     "state.position", "is not a feature key under steps/"),
    ({"encoding = \"absolute_eef\"": 'encoding = "joint_delta"'}, "action.encoding",
     "'joint_delta' is refused: Seer predicts end-effector deltas"),
    ({"encoding = \"absolute_eef\"": 'encoding = "delta_eef"'}, "action.delta_from",
     "applies to encoding = 'absolute_eef' only"),
    ({"fixed_scale =": "fixed_scale = [50.0, 20.0]"}, "action.fixed_scale", "expected 6 positive multipliers"),
    ({"closed = 1.0": "closed = 0.0"}, "state.gripper.closed", "equals open (0.0): one value cannot mean both"),
    ({"type = \"binary\"": 'type = "relative"'}, "state.gripper.type", "'relative' is not one of binary"),
    ({"keys = [": 'instruction = "pick"\nkeys = ["episode_metadata/instruction"]'}, "language",
     "give either keys"),
    ({"[language]": "", "keys = [": ""}, "language", "give either keys"),
    ({"[action.gripper]": "[action.grip]"}, "action.grip", "unknown field"),
    ({"delta_frame =": 'delta_frame = "camera"'}, "action.delta_frame", "'camera' is not one of local, world"),
    ({"primary =": 'primary = "steps/observation/front_rgb[0]"'}, "images.primary", "an image key takes no index"),
    ({"rotation_format = \"quat_wxyz\"  # the driver": 'rotation_format = "quat_wxyz"\nangle_unit = "deg"'},
     "state.angle_unit", "applies to euler_* and rotvec rotations, not quat_wxyz"),
    ({"control_rate_hz =": "control_rate_hz = 0"}, "control_rate_hz", "is not a positive rate"),
]


@pytest.mark.parametrize("replace, field, problem", BAD_SPECS, ids=[f for _, f, _ in BAD_SPECS])
def test_a_bad_spec_stops_with_one_line_naming_the_field(tmp_path, replace, field, problem):
    path = _write(tmp_path, _my_robot(**replace))
    with pytest.raises(SpecError) as e:
        std.get_spec(path)
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"{path}: {field}: ") and problem in message, message


def test_file_level_spec_errors_are_one_line(tmp_path):
    cases = [
        (_write(tmp_path, "name = 'x'\n[state\n", "syntax.toml"), "not valid TOML"),
        (_write(tmp_path, 'extends = "nope.toml"\nname = "x"\n', "orphan.toml"), "extends: spec file"),
        (_write(tmp_path, 'extends = "loop_b.toml"\n', "loop_a.toml"), "extends: loops"),
        (_write(tmp_path, 'extends = "droid_x"\n', "unknown.toml"), "unknown dataset spec 'droid_x'"),
        (_write(tmp_path, 'name = "x"\n[images]\nprimary = "steps/observation/a"\n', "partial.toml"), "state: missing table"),
    ]
    _write(tmp_path, 'extends = "loop_a.toml"\n', "loop_b.toml")
    for path, problem in cases:
        with pytest.raises(SpecError) as e:
            std.get_spec(path)
        assert "\n" not in str(e.value) and problem in str(e.value), str(e.value)
    with pytest.raises(KeyError, match="unknown dataset spec 'nope'; shipped: bridge, calvin"):
        std.get_spec("nope")


def test_extends_overrides_a_shipped_spec(tmp_path):
    path = _write(tmp_path, """\
        extends = "droid"
        name = "droid_wrist_primary"
        [images]
        primary = "steps/observation/wrist_image_left"
        wrist = "steps/observation/exterior_image_2_left"
        """)
    spec = std.get_spec(path)
    assert spec.primary.endswith("wrist_image_left") and spec.wrist.endswith("exterior_image_2_left")
    assert spec.fields["action"] == std.SPECS["droid"].fields["action"] and spec.keep is not None


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    return rf.write_foreign(str(tmp_path_factory.mktemp("foreign")))


DATA_MISMATCHES = [
    ({"position = \"steps/observation/eef_position\"": 'position = "steps/observation/eef_positon"'},
     "steps/observation/eef_positon", "missing from the FeaturesDict (did you mean steps/observation/eef_position?)"),
    ({"position = \"steps/observation/eef_position\"": 'position = "steps/observation/front_rgb"'},
     "steps/observation/front_rgb", "is an image (24, 32, 3), not numeric; spec 'my_robot' reads it as state.position"),
    ({"rotation = \"steps/observation/eef_orientation\"": 'rotation = "steps/observation/eef_orientation[1:5]"'},
     "steps/observation/eef_orientation", "reads index 4 of it as state.rotation, so it needs at least 5"),
    ({"position = \"steps/observation/eef_position\"": 'position = "steps/observation/joint_positions"'},
     "steps/observation/joint_positions", "(7 values); spec 'my_robot' reads it whole as state.position, which "
                                         "takes 3: index the key"),
    ({"keys = [": 'keys = ["episode_metadata/operator", "steps/observation/gripper"]'}, "steps/observation/gripper",
     "is numeric with per-step shape (), not text; spec 'my_robot' reads it as language.keys[1]"),
]


@pytest.mark.parametrize("replace, key, problem", DATA_MISMATCHES, ids=[k for _, k, _ in DATA_MISMATCHES])
def test_a_spec_that_does_not_match_the_features_stops_at_open(tmp_path, foreign, replace, key, problem):
    path = _write(tmp_path, _my_robot(**replace))
    with pytest.raises(DataError) as e:
        TfdsSource(f"{foreign}@{path}", image_size=16)
    message = str(e.value)
    assert "\n" not in message and message.startswith(f"dataset 'my_robot' key {key}: ") and problem in message, message


VALUE_MISMATCHES = [
    ({"rotation = \"steps/observation/eef_orientation\"": 'rotation = "steps/observation/joint_positions[0:4]"'},
     "steps/observation/joint_positions[0:4]", "has norm", "is rotation_format = 'quat_wxyz' right?"),
    ({"closed = 1.0": "closed = 0.5"}, "steps/observation/gripper", "state.gripper value 1 at step 7 lies outside "
                                                                    "the declared range (open = 0, closed = 0.5)", ""),
]


@pytest.mark.parametrize("replace, key, problem, hint", VALUE_MISMATCHES, ids=["quaternion", "gripper range"])
def test_values_that_do_not_fit_the_spec_name_key_and_step(tmp_path, foreign, replace, key, problem, hint):
    path = _write(tmp_path, _my_robot(**replace))
    src = TfdsSource(f"{foreign}@{path}", image_size=16)
    with pytest.raises(DataError) as e:
        list(src.read([0]))
    message = str(e.value)
    assert "\n" not in message and f"episode 0 of split 'train' key {key}: " in message, message
    assert problem in message and hint in message, message


def test_the_filter_and_fixed_instruction(tmp_path, foreign):
    path = _write(tmp_path, _my_robot(**{"keys = [": 'instruction = "tidy up"'}) + textwrap.dedent("""\
        [filter]
        key = "episode_metadata/instruction"
        contains = "block 1"
        """))
    src = TfdsSource(f"{foreign}@{path}", image_size=16, images=False)
    items = list(src.read(src.positions))
    assert [i.trajectory is not None for i in items] == [False, True, False, False]
    assert items[0].reason == "episode_metadata/instruction does not contain 'block 1'"
    assert set(items[1].trajectory.language.ravel()) == {"tidy up"}
    path = _write(tmp_path, _my_robot() + '[filter]\nkey = "episode_metadata/operator"\nequals = "bob"\n', "eq.toml")
    assert all(i.trajectory is None for i in TfdsSource(f"{foreign}@{path}", images=False).read([0, 1]))
