"""Record CRCs: a flipped byte is a named error with the file and offset, skip_bad skips and counts it, and
`seer-jax data verify` names every problem of a data set on one line."""

import glob
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from data_pipelines import tfrecord
from data_pipelines.errors import CorruptRecordError
from data_pipelines.images import encode_jpeg
from data_pipelines.loader import from_directory
from data_pipelines.source_tfds import TfdsSource
from seer_jax.data_specs import loader_spec
from seer_jax.envs.playtable_schema import playtable_features
from seer_jax.envs.synthetic import synthetic_episode
from data_pipelines.tf_setup import tf
from data_pipelines.verify import run as verify
from data_pipelines.writer import write_rlds
from seer_jax.cli import main as cli


def _write(root, name, edit=None, n=4):
    eps = [synthetic_episode(i, 6, 16, seed=1) for i in range(n)]
    if edit:
        edit(eps)
    return write_rlds(str(root), name, playtable_features(16), eps)


def _shard(builder_dir):
    (path,) = glob.glob(os.path.join(builder_dir, "*.tfrecord-*"))
    return path


def _records(path):
    """(offset, data length) of each record, from the file's own headers."""
    return [(off, len(data)) for off, data, _ in tfrecord.scan(path, os.path.getsize(path))]


def _flip(path, at):
    data = bytearray(open(path, "rb").read())
    data[at] ^= 0x5A
    open(path, "wb").write(bytes(data))


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return _write(tmp_path_factory.mktemp("clean"), "playtable_crc")


@pytest.fixture
def copy_of(tmp_path):
    def copy(builder_dir):
        out = tmp_path / "copy" / os.path.relpath(builder_dir, os.path.dirname(os.path.dirname(builder_dir)))
        shutil.copytree(builder_dir, out)
        return str(out)
    return copy


def test_crc32c_matches_the_standard_and_tensorflow(tmp_path):
    assert tfrecord.crc32c_numpy(b"123456789") == 0xE3069283  # the CRC-32C check value
    rng = np.random.default_rng(0)
    for n in (0, 1, 1000, 64 * 1024 + 17, 300_001):  # the byte loop and the lane path
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert tfrecord.crc32c_numpy(data) == tfrecord.crc32c(data)
        assert tfrecord.crc32c_numpy(data) == tfrecord._bytewise(0xFFFFFFFF, data) ^ 0xFFFFFFFF
    path = str(tmp_path / "tf.tfrecord")
    payloads = [b"", b"x", rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()]
    with tf.io.TFRecordWriter(path) as w:  # TensorFlow's framing and masked CRCs
        for p in payloads:
            w.write(p)
    assert [(d, problem) for _, d, problem in tfrecord.scan(path, os.path.getsize(path))] == [(p, "") for p in payloads]


def test_flipped_byte_is_a_named_error_with_file_and_offset(clean, copy_of):
    d = copy_of(clean)
    path = _shard(d)
    off, n = _records(path)[2]
    _flip(path, off + tfrecord.HEADER + n // 2)
    with pytest.raises(tf.errors.DataLossError):  # TensorFlow's own reader agrees the record is corrupt
        list(tf.data.TFRecordDataset(path))
    src = TfdsSource(d, image_size=16)
    assert len(list(src.read([0, 1]))) == 2
    with pytest.raises(CorruptRecordError, match=r"dataset 'playtable_crc' episode 2 of split 'train' key record: "
                                                 rf".*{os.path.basename(path)}: record at byte {off}: the data's "
                                                 r"CRC does not match") as e:
        list(src.read([3, 2, 0]))
    assert (e.value.path, e.value.offset) == (path, off)


def test_corrupt_header_stops_at_open_with_file_and_offset(clean, copy_of):
    d = copy_of(clean)
    path = _shard(d)
    off, _ = _records(path)[1]
    _flip(path, off + 2)  # the length field
    with pytest.raises(CorruptRecordError, match=rf"record at byte {off}: the length field's CRC does not match") as e:
        TfdsSource(d, image_size=16)
    assert (e.value.path, e.value.offset) == (path, off)


def test_skip_bad_skips_and_counts_a_corrupt_record(clean, copy_of, tiny, caplog):
    d = copy_of(clean)
    path = _shard(d)
    off, n = _records(path)[1]
    _flip(path, off + tfrecord.HEADER + n - 3)
    items = list(TfdsSource(d, image_size=16, skip_bad=True).read([0, 1, 2, 1, 3]))
    assert [i.pos for i in items] == [0, 1, 2, 1, 3]
    assert [i.trajectory is not None for i in items] == [True, False, True, False, True]
    assert items[1].bad and f"record at byte {off}" in items[1].reason
    assert any("skip_bad: skipping" in r.getMessage() and "CRC" in r.getMessage() for r in caplog.records)
    it = from_directory(d, loader_spec(tiny(skip_bad=True)), batch_size=8, process_index=0, process_count=1)
    try:
        assert next(it)["frames"].shape[0] == 8
        counts = it.counts()[0]
        assert counts["skipped_bad"] >= 1 and any("CRC" in r for r in counts["bad"])
    finally:
        it.close()


def test_verify_passes_a_good_set_and_names_every_problem(clean, copy_of, tmp_path, capsys):
    assert cli(["data", "verify", clean]) == 0
    out = capsys.readouterr().out
    assert "4 records, 4 episodes checked" in out and "no problems found" in out

    crc = copy_of(clean)
    path = _shard(crc)
    off, n = _records(path)[3]
    _flip(path, off + tfrecord.HEADER + n // 3)

    def spoil(eps):
        eps[0]["steps"][3]["observation"]["scene_obs"] = np.full(8, np.nan, np.float32)
        eps[1]["steps"][2]["action"] = np.array([0, 0, 0, 0, 0, 0, 3], np.float32)
        eps[2]["steps"][1]["observation"]["rgb_static"] = encode_jpeg(np.zeros((20, 16, 3), np.uint8))

    _write(tmp_path / "copy", "playtable_values", spoil)
    assert verify(str(tmp_path / "copy")) == 1  # a folder holding both data sets
    lines = capsys.readouterr().out.splitlines()
    problems = lines[lines.index("4 problem(s):") + 1:]
    assert len(problems) == 4
    expected = [rf"episode 3 .* key record: {re.escape(path)}: record at byte {off}: the data's CRC does not match",
                r"episode 0 .* key steps/observation/scene_obs: 8 non-finite value\(s\), the first nan at step 3",
                r"episode 1 .* key steps/action\[6\]: action.gripper value 3 at step 2 lies outside the declared "
                r"range \(open = 1, closed = -1\)",
                r"episode 2 .* key steps/observation/rgb_static\[step 1\]: decodes to shape \(20, 16, 3\), "
                r"features.json says \(16, 16, 3\)"]
    for pattern in expected:
        assert sum(bool(re.search(pattern, p)) for p in problems) == 1, (pattern, problems)


def test_verify_rejects_a_missing_path_before_tensorflow_loads(tmp_path):
    code = ("import sys; from seer_jax.cli import main; rc = main(['data', 'verify', sys.argv[1]]); "
            "print('tensorflow loaded' if 'tensorflow' in sys.modules else 'no tensorflow'); sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "nowhere")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr
    message, loaded = p.stdout.splitlines()  # one line, and TensorFlow never imported
    assert message.startswith("seer-jax data verify: ") and "not found" in message and "nowhere" in message
    assert loaded == "no tensorflow"
