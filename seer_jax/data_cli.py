"""`seer-jax data ...`: stats, convert-libero, convert-calvin, inspect, verify, precompute-features, build-sim.

(`seer-jax bench data` lives in `seer_jax.data_bench`.)
"""

from __future__ import annotations

import json
import os

from seer_jax.cli import add_preset_arguments

INSPECT_EPISODES, PROPOSE_EPISODES = 200, 10


def _entry(entry: str, data_dir: str | None, command: str) -> str:
    """A data set entry as its absolute builder directory and spec, checked before TensorFlow loads (one line
    if the data set or the spec file is absent, or the spec is bad)."""
    from data_pipelines.standardize import SpecError, checked_entry

    try:
        return checked_entry(entry, data_dir)
    except (FileNotFoundError, KeyError, SpecError) as e:
        raise SystemExit(f"seer-jax data {command}: {e.args[0] if isinstance(e, KeyError) else e}") from None


def _stats(args) -> int:
    entry = _entry(args.dataset, args.data_dir, "stats")
    from data_pipelines import stats
    from data_pipelines.errors import DataError
    from data_pipelines.source_tfds import TfdsSource

    try:
        src = TfdsSource(entry, args.data_dir, args.split, images=False, skip_bad=args.skip_bad)
        result = stats.compute(src, max_samples=args.max_samples)
    except (DataError, KeyError) as e:  # bad data, or an unknown dataset spec
        raise SystemExit(f"seer-jax data stats: {e.args[0] if isinstance(e, KeyError) else e}") from None
    path = stats.save(result, args.out or stats.default_path(src.builder_dir, src.spec.name, src.split))
    print(f"{result['num_episodes']} episodes, {result['num_transitions']} transitions; filtered "
          f"{result['filtered']}, skipped {result['skipped_bad']} bad; wrote {path}")
    return 0


def _convert_libero(args) -> int:
    from data_pipelines.convert_libero import convert_libero

    path = convert_libero(args.hdf5_dir, args.out, args.name, args.reference_orientation, args.overwrite)
    print(f"wrote {path}")
    return 0


def _convert_calvin(args) -> int:
    from data_pipelines.convert_calvin import convert_calvin

    for path in convert_calvin(args.dir, args.out, args.name, args.play, args.except_lang_idx, args.overwrite):
        print(f"wrote {path}")
    return 0


def _verify(args) -> int:
    from data_pipelines.verify import run

    return run(args.path, args.data_dir, args.split, None if args.episodes == 0 else args.episodes)


def _inspect(args) -> int:
    entry = _entry(args.path, args.data_dir, "inspect")
    if args.propose_spec is not None and "@" in entry:
        raise SystemExit("seer-jax data inspect: --propose-spec reads the data set without a spec; drop the '@...'")
    from data_pipelines.errors import DataError

    episodes = args.episodes if args.episodes is not None else (PROPOSE_EPISODES if args.propose_spec is not None
                                                                  else INSPECT_EPISODES)
    try:
        if args.propose_spec is not None:
            from data_pipelines.propose_spec import run as propose

            propose(entry, args.split, episodes or None, args.propose_spec or None)
            return 0
        from data_pipelines.inspect_data import run

        run(entry, args.data_dir, args.split, args.image_size, args.window, args.seq_len,
            None if episodes == 0 else episodes, args.windows, args.sheet, args.json)
    except (DataError, KeyError, FileExistsError) as e:  # bad data, an unknown spec, a draft already there
        raise SystemExit(f"seer-jax data inspect: {e.args[0] if isinstance(e, KeyError) else e}") from None
    return 0


def _precompute(args) -> int:
    from seer_jax.train.cli import config_from_args

    cfg = config_from_args(args, "data precompute-features")  # checked before JAX and TensorFlow load

    from data_pipelines.errors import DataError
    from data_pipelines.feature_store import FeatureStoreError
    from seer_jax.train.precompute import precompute_features

    try:
        precompute_features(cfg, os.path.abspath(args.out), args.split or ["train"], args.batch_size, args.dtype,
                            args.overwrite)
    except (FeatureStoreError, DataError, FileNotFoundError) as e:
        raise SystemExit(f"seer-jax data precompute-features: {e}")
    return 0


def _build_sim(args) -> int:
    try:
        from seer_jax.envs.build_data import build_dataset
        from seer_jax.envs.experts import ExpertConfig
        from seer_jax.envs.render import RendererUnavailable
    except ImportError as e:  # imported only here: JAX and MuJoCo, which the other data commands do not need
        raise SystemExit(f"seer-jax data build-sim needs the MJX playtable (the sim extra: pip install "
                         f"'seer-jax[sim]'); import failed: {e}") from None
    tasks = [t.strip() for t in args.tasks.split(",")] if args.tasks else None
    try:
        r = build_dataset(os.path.abspath(args.out), args.variants, args.episodes_per_task, args.play_episodes,
                          args.image_size, args.seed, num_envs=args.num_envs, play_steps=args.play_steps,
                          tasks=tasks, render_backend=args.render, overwrite=args.overwrite,
                          expert=ExpertConfig(speed=args.expert_speed, noise=args.expert_noise), mode=args.mode,
                          chain_episodes=args.chain_episodes, chain_length=args.chain_length,
                          label_tail=args.label_tail)
    except (ValueError, FileExistsError, RendererUnavailable) as e:
        raise SystemExit(f"seer-jax data build-sim: {e}") from None
    print(json.dumps(r, indent=2))
    return 0


BUILD_SIM = """\
Language-annotated expert demonstrations and play data of the MJX playtable, as RLDS (the sim extra).

Two TFDS data sets are written under --out: playtable_demos (one episode per successful expert run of one
task, ending at the step its detector fired) and playtable_play (--play-episodes language-free episodes of
random valid task sequences, --play-steps long). Failed demonstrations are not written; their count is
reported. --mode chained (or both) writes playtable_chained instead of (or beside) playtable_demos: long
expert play of chained subtasks from random start poses, cut into windows labelled by the task detectors
that fired (hindsight labels), one episode each. Train on one with --data OUT/playtable_demos
(docs/playtable.md)."""


INSPECT = """\
Schema, counts, standardized action/state ranges, instructions and a contact sheet of windows.

With --propose-spec, a data set that no shipped spec reads gets a draft spec instead: image keys by shape
and name, state and action keys by name and size, the gripper's range and which end is open, language
keys, every guess marked, and the value ranges of every key. Edit it, then inspect and train with
PATH@OUT.toml (docs/data.md, 'Your own data set')."""


def _add_build_sim(sub) -> None:
    p = sub.add_parser("build-sim", help="build MJX playtable demonstrations and play data (RLDS; the sim extra)",
                       description=BUILD_SIM)
    p.add_argument("--variants", default="A,B,C",
                   help="comma-separated scene variants: A-D, and random layouts R<seed> or ranges such as "
                        "R0-R7 (more layout variety; docs/playtable.md); default A,B,C")
    p.add_argument("--episodes-per-task", type=int, default=10, help="demonstrations per task and variant")
    p.add_argument("--play-episodes", type=int, default=0, help="language-free play episodes (default 0: none)")
    p.add_argument("--play-steps", type=int, default=240, help="steps of each play episode")
    p.add_argument("--out", required=True, help="TFDS data dir to write into")
    p.add_argument("--image-size", type=int, default=128, help="camera images' side in pixels (default 128)")
    p.add_argument("--tasks", help="comma-separated subset of tasks (default: all)")
    p.add_argument("--num-envs", type=int, default=32,
                   help="worlds simulated together (at most what one variant needs)")
    p.add_argument("--render", default="auto", choices=("auto", "warp", "mujoco"),
                   help="renderer: auto picks what this machine has (seer_jax.envs.render)")
    p.add_argument("--expert-noise", type=float, default=0.05, help="std of the experts' action noise")
    p.add_argument("--expert-speed", type=float, default=1.0, help="the experts' speed factor (1 = nominal)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start states, noise and play sequences")
    p.add_argument("--overwrite", action="store_true", help="replace data sets already in --out")
    p.add_argument("--mode", default="demos", help="demos (home-start demonstrations, the default), chained "
                                                   "(hindsight-labelled chained play) or both")
    p.add_argument("--chain-episodes", type=int, default=100, help="chains of chained play per variant")
    p.add_argument("--chain-length", type=int, default=5, help="subtasks per chain (default 5)")
    p.add_argument("--label-tail", type=int, default=0,
                   help="steps a labelled window runs past its detector's firing (default 0)")
    p.set_defaults(func=_build_sim)


def register(subparsers, name: str, help_text: str) -> None:
    parser = subparsers.add_parser(name, help=help_text, description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    parser.set_defaults(func=lambda args: parser.print_help() or 2)

    p = sub.add_parser("stats", help="normalization statistics of a dataset (JSON beside the data)")
    p.add_argument("dataset", help="builder dir, dataset dir or name under --data-dir; 'PATH@SPEC' names the "
                                   "dataset spec (a shipped name or a .toml file)")
    p.add_argument("--data-dir", default=None, help="TFDS data dir to look data set names up in")
    p.add_argument("--split", default="train", help="TFDS split (slices allowed: train[:90%%]; default train)")
    p.add_argument("--out", default=None, help="JSON path (default: beside the data, else ~/.cache/seer_jax/stats)")
    p.add_argument("--max-samples", type=int, default=2_000_000, help="transitions kept for the quantiles")
    p.add_argument("--skip-bad", action="store_true", help="skip (and count) bad episodes instead of stopping")
    p.set_defaults(func=_stats)

    p = sub.add_parser("convert-libero", help="LIBERO *_demo.hdf5 files -> RLDS")
    p.add_argument("hdf5_dir", help="the folder of a LIBERO suite's *_demo.hdf5 files")
    p.add_argument("out", help="TFDS data dir to write into")
    p.add_argument("--name", default=None, help="dataset name (default: the HDF5 folder's name)")
    p.add_argument("--reference-orientation", action="store_true",
                   help="store the reference's axis-angle-read-as-Euler orientation instead of true Euler")
    p.add_argument("--overwrite", action="store_true", help="replace a data set of that name in OUT")
    p.set_defaults(func=_convert_libero)

    p = sub.add_parser("convert-calvin", help="a CALVIN split folder (episode_*.npz) -> RLDS")
    p.add_argument("dir", help="e.g. task_ABC_D/training")
    p.add_argument("out", help="TFDS data dir to write into")
    p.add_argument("--name", default=None, help="dataset name (default: calvin for 'training', else calvin_<dir>)")
    p.add_argument("--play", choices=("outside", "all", "none"), default="outside",
                   help="language-free play segments: frames outside annotations (default), whole recordings, none")
    p.add_argument("--except-lang-idx", default=None, help="take play segments from this (N, 2) .npy instead")
    p.add_argument("--overwrite", action="store_true", help="replace a data set of that name in OUT")
    p.set_defaults(func=_convert_calvin)

    p = sub.add_parser("inspect", help="schema, counts, ranges and a contact sheet of windows; --propose-spec "
                       "drafts a dataset spec", description=INSPECT)
    p.add_argument("path", help="builder dir, dataset dir or name under --data-dir ('PATH@SPEC' names the "
                                "dataset spec: a shipped name or a .toml file)")
    p.add_argument("--data-dir", default=None, help="TFDS data dir to look data set names up in")
    p.add_argument("--split", default="train", help="TFDS split (default train)")
    p.add_argument("--episodes", type=int, default=None, help=f"episodes to scan (0 = all; default "
                   f"{INSPECT_EPISODES}, {PROPOSE_EPISODES} with --propose-spec)")
    p.add_argument("--propose-spec", nargs="?", const="", default=None, metavar="OUT.toml",
                   help="write a draft dataset spec proposed from the FeaturesDict and the first episodes, every "
                        "guess marked (default file ./<name>.toml)")
    p.add_argument("--windows", type=int, default=4, help="windows on the contact sheet")
    p.add_argument("--window", type=int, default=13, help="L frames per window")
    p.add_argument("--seq-len", type=int, default=10, help="K: frames the model reads (green border)")
    p.add_argument("--image-size", type=int, default=224, help="side the views are resized to (default 224)")
    p.add_argument("--sheet", default="windows.png", help="contact sheet PNG path ('' = none)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_inspect)

    p = sub.add_parser("verify", help="check a data set end to end: record CRCs, schema, images, value ranges, "
                       "NaN/inf; one line per problem, exit status 1 if any")
    p.add_argument("path", help="builder dir, dataset dir, name under --data-dir, or a folder of data sets "
                                "('PATH@SPEC' names the dataset spec)")
    p.add_argument("--data-dir", default=None, help="TFDS data dir to look names up in")
    p.add_argument("--split", action="append", help="split to check (repeatable; default: every split)")
    p.add_argument("--episodes", type=int, default=0, help="episodes per split parsed and value-checked "
                                                           "(0 = all); CRCs are checked for every record")
    p.set_defaults(func=_verify)

    p = sub.add_parser("precompute-features", help="run the frozen MAE encoder over data sets and store the "
                       "features for frozen-feature training (data.features_dir)")
    add_preset_arguments(p, "the preset the features are for (its model and train.init_from give the encoder); "
                            "--config is the older spelling", required=True, older="--config",
                         overrides_help="config overrides (also accepted after --data)")
    p.add_argument("--data", nargs="+", metavar="DIR", help="data sets (sets data.datasets; default: the config's), "
                   "as for seer-jax train --data")
    p.add_argument("--out", required=True, help="the features directory (train with data.features_dir=OUT)")
    p.add_argument("--split", action="append", help="split to precompute (repeatable; default train)")
    p.add_argument("--batch-size", type=int, default=64, help="frames (x 2 views) per encoder call")
    p.add_argument("--dtype", choices=("float16", "float32"), default="float16", help="stored feature dtype")
    p.add_argument("--overwrite", action="store_true", help="replace a store computed by another encoder")
    p.set_defaults(func=_precompute)

    _add_build_sim(sub)
