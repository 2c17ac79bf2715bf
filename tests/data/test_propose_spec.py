"""`seer-jax data inspect PATH --propose-spec`: the draft of each shipped fixture agrees with its hand-written
spec on what can be inferred from the features and a few episodes; the draft of a foreign set, edited as
docs/data.md says, reads the set as the hand-written spec does."""

import os
import tomllib

import numpy as np
import pytest

from data_pipelines import standardize as std
from data_pipelines.propose_spec import draft_spec
from data_pipelines.source_tfds import TfdsSource
from data_pipelines.standardize import spec_file
from data_pipelines.tf_setup import tfds
from seer_jax.cli import main
import rlds_fixtures as rf
from test_dataset_specs import MY_ROBOT, shipped_fixtures

COMMON = ("images.primary", "images.wrist", "state.position", "state.rotation", "state.rotation_format",
          "action.encoding", "action.position", "action.rotation", "action.rotation_format", "action.gripper.key",
          "action.gripper.direction", "language.keys")
STATE_GRIPPER = ("state.gripper.key", "state.gripper.direction")
# Beyond COMMON, what each draft can infer. Not inferable: bridge's state gripper (the hand-written spec uses the
# previous command instead of the logged opening), continuous vs binary commands that only take two values,
# the exact open / closed values of an opening whose full range the episodes do not reach, and control rates.
INFERABLE = {
    "droid": STATE_GRIPPER + ("action.delta_from", "action.delta_frame", "filter.key", "filter.contains"),
    "bridge": (),
    "fractal": STATE_GRIPPER + ("state.gripper.type", "state.gripper.open", "state.gripper.closed",
                                "action.gripper.type", "action.gripper.open", "action.gripper.closed"),
    "taco_play": STATE_GRIPPER + ("state.gripper.type", "state.gripper.open", "state.gripper.closed"),
    "libero": ("state.gripper.type", "state.fingers", "action.gripper.open", "action.gripper.closed"),
    "calvin": STATE_GRIPPER + ("state.gripper.type", "step_id", "action.gripper.open", "action.gripper.closed"),
    "sim": STATE_GRIPPER + ("state.gripper.open", "state.gripper.closed", "action.gripper.open",
                            "action.gripper.closed"),
}


def _value(fields: dict, path: str, sizes: dict):
    """A field of a normalized spec, refs as (key, indices) so that 'KEY' and 'KEY[0:3]' of a 3-value key agree."""
    *parents, leaf = path.split(".")
    node = fields
    for p in parents:
        node = node.get(p) or {}
    if leaf == "direction":
        return np.sign(node["closed"] - node["open"])
    value = node.get(leaf)
    if isinstance(value, str) and spec_file.parse_ref(value)[0] in sizes:
        key, index = spec_file.parse_ref(value)
        return key, tuple(index if index is not None else range(sizes[key]))
    return value


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    return shipped_fixtures(str(tmp_path_factory.mktemp("shipped")))


@pytest.mark.parametrize("name", sorted(INFERABLE))
def test_the_draft_of_a_shipped_fixture_matches_its_spec(shipped, name):
    builder_dir = shipped[name].partition("@")[0]
    draft, text, verdict = draft_spec(builder_dir)
    assert verdict.startswith("This draft reads the")
    proposed = spec_file.normalize(tomllib.loads(text), "draft")  # the written file says what the dict says
    assert proposed == spec_file.normalize(draft, "draft")
    shapes = std.feature_shapes(tfds.builder_from_directory(builder_dir).info.features)
    sizes = {k: int(np.prod(v)) for k, v in shapes.items() if isinstance(v, tuple) and v[:1] != ("image",)}
    want = std.SPECS[name].fields
    for path in COMMON + INFERABLE[name]:
        assert _value(proposed, path, sizes) == _value(want, path, sizes), path
    assert "# GUESS" in text


def test_propose_spec_command_and_the_documented_edits(tmp_path, capsys):
    foreign = rf.write_foreign(str(tmp_path / "data"))
    out = str(tmp_path / "my_robot.toml")
    assert main(["data", "inspect", foreign, "--propose-spec", out]) == 0
    printed = capsys.readouterr().out
    assert f"wrote the draft spec {out}" in printed and "This draft reads the 4 sampled episodes" in printed
    text = open(out).read()
    assert text.count('rotation_format = "quat_xyzw"') == 2 and "# TODO: the recording's control rate" in text
    assert "# steps/observation/eef_orientation  float32 (4,)  min" in text  # the value ranges seen
    with pytest.raises(SystemExit, match="exists; name another file"):
        main(["data", "inspect", foreign, "--propose-spec", out])
    with pytest.raises(SystemExit, match="--propose-spec reads the data set without a spec"):
        main(["data", "inspect", f"{foreign}@sim", "--propose-spec", str(tmp_path / "other.toml")])

    # docs/data.md: the driver logs quaternions w first, so both rotation formats change; then the draft reads the
    # set as the hand-written spec does
    edited = text.replace('rotation_format = "quat_xyzw"', 'rotation_format = "quat_wxyz"')
    edited = edited.replace("# TODO: the recording's control rate, e.g. control_rate_hz = 10.0", "control_rate_hz = 10.0")
    with open(out, "w") as f:
        f.write(edited)
    mine = TfdsSource(f"{foreign}@{out}", image_size=16, images=False)
    hand = TfdsSource(f"{foreign}@{MY_ROBOT}", image_size=16, images=False)
    for a, b in zip(mine.read(mine.positions), hand.read(hand.positions)):
        for field in ("state", "action", "language"):
            np.testing.assert_array_equal(getattr(a.trajectory, field), getattr(b.trajectory, field))
    assert mine.spec.fields["control_rate_hz"] == 10.0
    assert main(["data", "inspect", f"{foreign}@{os.path.relpath(out)}", "--json", "--sheet", "",
                 "--image-size", "16"]) == 0
    assert '"standardize": "my_robot"' in capsys.readouterr().out


def test_joint_space_actions_are_proposed_and_refused(tmp_path):
    from data_pipelines.writer import write_rlds

    F = tfds.features
    features = F.FeaturesDict({"steps": F.Dataset({
        "observation": F.FeaturesDict({"front_rgb": F.Image(shape=(24, 32, 3), dtype=np.uint8, encoding_format="jpeg"),
                                       "eef_position": F.Tensor(shape=(3,), dtype=np.float32),
                                       "joint_positions": F.Tensor(shape=(7,), dtype=np.float32)}),
        "action": F.Tensor(shape=(8,), dtype=np.float32),  # joint targets + gripper
        "is_first": F.Scalar(dtype=np.bool_), "is_last": F.Scalar(dtype=np.bool_),
        "is_terminal": F.Scalar(dtype=np.bool_)})})
    episodes = []
    for e in range(2):
        steps = []
        for step in rf.foreign_episode(e, 6)["steps"]:
            obs, q = step["observation"], step["observation"]["joint_positions"]
            steps.append({"observation": {k: obs[k] for k in ("front_rgb", "eef_position", "joint_positions")},
                          "action": np.concatenate([q + 0.01, [step["action"]["gripper"]]]).astype(np.float32),
                          **{k: step[k] for k in ("is_first", "is_last", "is_terminal")}})
        episodes.append({"steps": steps})
    draft, text, verdict = draft_spec(write_rlds(str(tmp_path), "arm_joints", features, episodes))
    assert draft["action"]["encoding"] == "joint_position" and "TODO: the actions look joint-space" in text
    assert "action.encoding: 'joint_position' is refused: Seer predicts end-effector deltas" in verdict
