"""What a user's terminal shows stays clean: no TFDS "downloading" line or nested bars while writing, one
progress bar at a time in training, no TensorFlow warnings at default verbosity after JAX, and no
"Failed to import warp" from MuJoCo's import probe."""

import os
import subprocess
import sys
import time

from tqdm import tqdm

from seer_jax.envs.playtable_schema import playtable_features
from seer_jax.envs.synthetic import synthetic_episode
from data_pipelines.writer import write_rlds
from seer_jax.train.logger import RunLogger

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CURSOR_UP = "\x1b[A"  # what a second tqdm bar prints to move between lines


def test_writing_rlds_prints_no_tfds_console_lines(tmp_path, capfd):
    with tqdm(total=1, desc="outer") as bar:
        write_rlds(tmp_path, "quiet", playtable_features(16), [synthetic_episode(0, 3, 16)])
        bar.update(1)
    out, err = capfd.readouterr()
    for noise in ("Downloading and preparing", "downloaded and prepared", "Generating", "Shuffling",
                  "Variant folder", CURSOR_UP):
        assert noise not in out + err, noise
    assert (tmp_path / "quiet" / "1.0.0" / "dataset_info.json").exists()


def test_the_training_bar_waits_for_the_setup_bars(tmp_path, capsys):
    logger = RunLogger(tmp_path, 4, 0, 2, progress=True, tensorboard=False)
    for _ in tqdm(range(3), desc="stats"):  # what the data set-up draws before the first step
        time.sleep(0.01)
    logger.train(1, {"total": 0.5, "lr": 1e-3})
    logger.close()
    err = capsys.readouterr().err
    assert "stats" in err and "1/4" in err and CURSOR_UP not in err


def _run(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("TF_CPP_MIN_LOG_LEVEL", "MUJOCO_GL")}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env,
                          timeout=300)


def test_tensorflow_warnings_stay_off_after_jax_set_its_log_level():
    p = _run("import jax, os; import data_pipelines.tf_setup; print(os.environ['TF_CPP_MIN_LOG_LEVEL'])")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["2"]
    assert "oneDNN custom operations" not in p.stderr


def test_mjx_import_probe_for_warp_is_silent_without_warp():
    block = ("import sys\n"
             "class Block:\n"
             "    @classmethod\n"
             "    def find_spec(cls, name, path=None, target=None):\n"
             "        if name.split('.')[0] == 'warp':\n"
             "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
             "sys.meta_path.insert(0, Block)\n")
    p = _run(block + "import seer_jax.envs.env\nfrom seer_jax.envs import render\n"
                     "print('warp', render.warp_available())\n")
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["warp", "False"], p.stdout
    assert "Failed to import" not in p.stdout + p.stderr
