"""The training loop end to end on the tiny preset: overfitting, exact resume, a save killed by SIGKILL."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from seer_jax.checkpoint import CheckpointManager, load_checkpoint
from seer_jax.config import get_preset, override
from seer_jax.train.loop import TrainError, train

from train_helpers import source_factory


# no dropout, a long schedule (its LR stays near the peak): the overfit test, shared by the accumulation test
OVERFIT = ["train.precision=fp32", "train.log_every=1", "train.checkpoint_every=1000", "train.lr=3e-3",
           "train.warmup_steps=10", "train.total_steps=2000", "model.dropout=0.0", "model.attn_dropout=0.0"]
FAST = ["train.precision=fp32", "train.log_every=1", "train.checkpoint_every=1", "train.keep_last=10"]


def _metrics(run_dir):
    rows = [json.loads(line) for line in open(run_dir / "metrics.jsonl")]
    return {r["step"]: r for r in rows if r["split"] == "train"}


def _params(run_dir, step):
    return jax.device_get(load_checkpoint(run_dir / "checkpoints", step)["params"])


def _assert_tree_close(a, b, atol):
    flat_a, flat_b = jax.tree_util.tree_leaves_with_path(a), jax.tree.leaves(b)
    assert len(flat_a) == len(flat_b)
    for (path, x), y in zip(flat_a, flat_b):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=atol, err_msg=jax.tree_util.keystr(path))


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """4 uninterrupted steps, a checkpoint after each."""
    cfg = override(get_preset("tiny"), FAST)
    run = tmp_path_factory.mktemp("ref")
    train(cfg, run, stop_at=4, make_source=source_factory(32), progress=False, tensorboard=False)
    return cfg, run


def test_overfits_tiny_dataset(tmp_path):
    # 4 windows, no dropout; the schedule is long so the LR stays near its peak for the 200 steps run
    cfg = override(get_preset("tiny"), OVERFIT)
    result = train(cfg, tmp_path, stop_at=200, make_source=source_factory(4), progress=False, tensorboard=False)
    m = _metrics(tmp_path)
    first, last = m[1]["total"], result["train"]["total"]
    assert result["step"] == 200 and last * 10 <= first, (first, last, {s: m[s]["total"] for s in range(0, 201, 25)[1:]})


def test_resume_is_exact(reference_run, tmp_path):
    cfg, ref = reference_run
    train(cfg, tmp_path, stop_at=2, make_source=source_factory(32), progress=False, tensorboard=False)
    with pytest.raises(TrainError, match="--resume"):
        train(cfg, tmp_path, stop_at=4, make_source=source_factory(32), progress=False, tensorboard=False)
    with pytest.raises(TrainError, match="train.lr"):
        train(override(cfg, ["train.lr=1e-2"]), tmp_path, resume=True, make_source=source_factory(32),
              progress=False, tensorboard=False)
    result = train(cfg, tmp_path, resume=True, stop_at=4, make_source=source_factory(32), progress=False,
                   tensorboard=False)
    assert result["step"] == 4
    a, b = _metrics(ref), _metrics(tmp_path)
    assert [a[s]["total"] for s in (1, 2, 3, 4)] == [b[s]["total"] for s in (1, 2, 3, 4)]  # same data order
    _assert_tree_close(_params(tmp_path, 4), _params(ref, 4), atol=1e-7)
    got = load_checkpoint(tmp_path, 4, load_train_state=True)
    assert got["data_state"] == {"position": 4} and int(got["train_state"]["step"]) == 4


CHILD = textwrap.dedent("""
    import os, signal, sys
    from seer_jax.config import get_preset, override
    from seer_jax import checkpoint
    from seer_jax.train.loop import train
    sys.path.insert(0, {test_dir!r})
    from test_loop import FAST
    from train_helpers import source_factory

    original = checkpoint.CheckpointManager.save
    def save_then_die(self, step, *args, **kwargs):
        started = original(self, step, *args, **kwargs)
        if step == 3:  # the async save of step 3 is in flight: its files are being written
            os.kill(os.getpid(), signal.SIGKILL)
        return started
    checkpoint.CheckpointManager.save = save_then_die
    train(override(get_preset("tiny"), FAST), sys.argv[1], stop_at=4, make_source=source_factory(32),
          progress=False, tensorboard=False)
""")


def test_sigkill_during_save_then_resume(reference_run, tmp_path):
    cfg, ref = reference_run
    code = CHILD.format(test_dir=os.path.dirname(__file__))
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-3000:]
    ckpts = tmp_path / "checkpoints"
    leftovers = [p.name for p in ckpts.iterdir() if not p.name.isdigit()]
    assert any(name.startswith("3.") for name in leftovers), leftovers  # killed while step 3 was being written
    with CheckpointManager(ckpts, read_only=True) as m:
        assert m.all_steps() == [1, 2], (m.all_steps(), leftovers)
    assert load_checkpoint(ckpts)["step"] == 2
    result = train(cfg, tmp_path, resume=True, stop_at=4, make_source=source_factory(32), progress=False,
                   tensorboard=False)
    assert result["step"] == 4
    assert not [p.name for p in ckpts.iterdir() if not p.name.isdigit()]  # the partial save was cleaned up
    _assert_tree_close(_params(tmp_path, 4), _params(ref, 4), atol=1e-7)
    assert _metrics(tmp_path)[3]["total"] == _metrics(ref)[3]["total"]


def _spec_factory(spec):
    """Synthetic windows whose metadata names one data set read with dataset spec `spec`."""
    make = source_factory(32)

    def factory(cfg, split, batch_size, process_index, process_count, seed, stats=None):
        source = make(cfg, split, batch_size, process_index, process_count, seed)
        source.metadata = lambda: {"datasets": [{"name": "my_robot", "spec": spec, "stats": None}]}
        return source
    return factory


def test_resume_refuses_a_changed_dataset_spec(tmp_path):
    cfg = override(get_preset("tiny"), FAST)
    spec = {"standardize": "my_robot", "fixed_scale": [50.0] * 6, "spec": {"control_rate_hz": 10.0}}
    train(cfg, tmp_path, stop_at=2, make_source=_spec_factory(spec), progress=False, tensorboard=False)
    edited = {**spec, "fixed_scale": [20.0] * 6}
    with pytest.raises(TrainError, match=r"^data set 'my_robot' is now read with another dataset spec than the "
                                         r"checkpoint's \(changed: fixed_scale\)"):
        train(cfg, tmp_path, resume=True, stop_at=3, make_source=_spec_factory(edited), progress=False,
              tensorboard=False)
    result = train(cfg, tmp_path, resume=True, stop_at=3, make_source=_spec_factory(spec), progress=False,
                   tensorboard=False)
    assert result["step"] == 3
