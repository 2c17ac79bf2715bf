"""Training from a resident copy of the data: windows and augmentation gathered inside jit, no TensorFlow.

A data set small enough for memory (the playtable sets of `seer-jax data build-sim`, a LIBERO suite) is
decoded once, through the loader's own reading, standardize and normalize code (`TfdsSource`,
`Normalizer`, the stats beside the data), into contiguous arrays:

  frames   uint8 (N, 2, S, S, 3)   every step's two views at model size (a missing wrist view is black)
  state    float32 (N, 7 | 8)      as the loader's batches carry it (finger positions with gripper_width)
  actions  float32 (N, 7)          normalised exactly as the loader normalises them
  episode, step  int32 (N,)        the frame's episode and its index in it
  ep_first, ep_len  int32 (E,)     where each episode's frames start, and how many it has
  windows  int32 (W, 2)            (episode, start) of every window, the loader's `window_starts` rule
  options, num_options  int32      per window, the ids of its distinct instructions (`window_instructions`)
  instructions                     the strings behind those ids (id 0 is "", a window without one)

and placed on the devices (replicated), or, when it does not fit them, kept in host memory. Beside them,
`clips` int32 (C,): the first window row of every clip of G = `data.windows_per_clip` windows (`clip_rows`;
with G = 1 every window is its own clip).
`ResidentBatches` makes the train step's batch (`GlobalBatches`' keys, dtypes and shapes) in one jitted
function of (arrays, batch index): it samples the windows, gathers frames, state and action chunks with the
loader's padding rule (frames past the end repeat the last one, masked; chunks past the end hold zero arm
values and the last gripper target, masked), applies the random shift (edge padding, an S x S crop at
offsets drawn from {1, ..., 2 pad}, per frame or per window: the same maths and range as
`data_pipelines.augment`, whose range never shifts by -pad; a change of it belongs there and here at once),
then the colour jitter (`data.color_jitter`: `augment.jitter_colors` on the shifted frames with the loader's
ranges, per frame or per window and view), and picks each window's instruction with the loader's rule. With
G > 1 a batch of B windows is B / G clips: the G + L - 1 frames of each clip are gathered and shifted once
(`clip_frames`, offsets per clip frame, so a frame shared by windows has the same pixels in each), the
per-window keys as for separate windows. `fuse` puts that function and the train step into one jitted call.
The source itself iterates per-host batches in the loader's schema (numpy, instruction strings,
`episode_step`), gathered by the same function on the CPU: what `GlobalBatches` takes, for validation and for
a set in host memory. `save` / `load` keep a decoded set as one .npz, for machines without TensorFlow.

Sampling. One data set: shuffled epochs, as the loader: each epoch visits every clip (every window, at
G = 1) of this host once, in an order that is a pseudo-random permutation of the clips (a swap-or-not shuffle
keyed by seed, host and epoch, computed per element inside jit). The loader's order is only approximately
random (a shuffle buffer of decoded episodes); this one is uniform over the whole set. Several data sets:
each sample picks its data set with the loader's mixture probabilities, then a clip of it uniformly (with
replacement; the loader keeps epochs per data set). Augmentation and instruction choice are drawn from
fold_in(key(seed), host, batch index). The sampler's state is the batch index, so resuming at a batch index
gives the same batches; the loader's iterator state cannot be resumed here, nor this one there.

Selection (`DataConfig.resident`): "off" uses the TFDS loader; "on" requires the resident set (a clear
error when the config or the memory does not allow it); "auto" uses it when the config allows it and the
decoded set fits `DEVICE_SHARE` of a device's memory (else `HOST_SHARE` of the host's available memory),
and falls back to the loader, saying why, otherwise. Not resident: frozen-feature mode and resized crops
(not applied inside jit).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from data_pipelines import augment as aug
from seer_contract.batch import CLIP_FRAMES, FRAMES

STATE_FORMAT = "seer-jax/resident-state/1"
DEVICE_SHARE = 0.4  # of one accelerator's memory: the rest is the training's
HOST_SHARE = 0.5  # of the host's available memory (decoding holds up to twice the set for a moment)
ESTIMATE_AFTER = 8  # episodes decoded before the set's size is extrapolated and checked
SHUFFLE_ROUNDS = 32
EMPTY = ""  # instruction id 0: a window without one


class NotResident(Exception):
    """Why a config's data is not trained resident (data.resident=auto falls back to the loader)."""


# ---------------------------------------------------------------------------------------------- selection
def config_blocker(cfg) -> str | None:
    """Why this config cannot train from a resident set, or None."""
    d = cfg.data
    if tuple(d.datasets) == ("synthetic",):
        return "--data synthetic is generated in memory already"
    if d.features_dir:
        return "frozen-feature mode (data.features_dir) reads stored MAE features, the resident set holds pixels"
    if d.crop_scale:
        return f"data.crop_scale={d.crop_scale} (resized crops) is not applied inside jit (set it to 0)"
    return None


def host_available_bytes() -> int:
    """MemAvailable of /proc/meminfo (physical memory where that is unreadable)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


@dataclass(frozen=True)
class Budget:
    """How much a resident set may take (bytes), and so where it goes: the devices (the CPU backend's are
    host memory), else host memory."""

    device: int | None  # bytes one local device may hold (None: the devices are the host's memory)
    host: int
    num_devices: int  # local devices: each holds a copy

    @staticmethod
    def measure() -> "Budget":
        devs = jax.local_devices()
        stats = devs[0].memory_stats() or {}
        limit = stats.get("bytes_limit") if devs[0].platform != "cpu" else None
        return Budget(int(limit * DEVICE_SHARE) if limit else None, int(host_available_bytes() * HOST_SHARE),
                      len(devs))

    def placement(self, nbytes: int) -> str | None:
        """"device", "host" or None (fits neither). Several processes keep their sets in host memory (each
        gathers its own share of the global batch, as the loader does)."""
        one = jax.process_count() == 1
        if self.device is None:  # the devices are the host's memory
            copies = self.num_devices if one else 1
            return None if nbytes * copies > self.host else "device" if one else "host"
        if nbytes <= self.device and one:
            return "device"
        return "host" if nbytes <= self.host else None

    def describe(self) -> str:
        gb = lambda b: f"{b / 2**30:.2f} GB"  # noqa: E731
        if self.device is None:
            return (f"{gb(self.host)} for {self.num_devices} device copies ({HOST_SHARE:.0%} of the host's available "
                    f"memory)")
        return (f"{gb(self.device)} per device ({DEVICE_SHARE:.0%} of its memory) or {gb(self.host)} of host "
                f"memory ({HOST_SHARE:.0%} of what is available)")


# ---------------------------------------------------------------------------------------------- decoding
def _options(language: np.ndarray, starts: np.ndarray, length: int, ids: dict) -> list[list[int]]:
    """Per window start, the ids of the window's instructions (`window_instructions`, ids added to `ids`)."""
    from data_pipelines.windows import window_instructions

    flat = set(language.reshape(-1).tolist())
    if flat <= {EMPTY}:
        return [[] for _ in starts]
    if len(flat) == 1:  # every step holds the same instruction: every window has just it
        (text,) = flat
        return [[ids.setdefault(text, len(ids))]] * len(starts)
    return [[ids.setdefault(t, len(ids)) for t in window_instructions(language, int(s), length)] for s in starts]


def clip_rows(episodes: np.ndarray, windows_per_clip: int) -> np.ndarray:
    """The first window rows of the clips of G = `windows_per_clip` windows, for window rows of `episodes`
    (each episode's windows are consecutive rows at consecutive starts): clips tile each episode's windows,
    the last one moved back to end at the episode's last window (repeating up to G - 1 windows of the clip
    before it), so every window of a clip is one of the loader's windows; an episode of fewer than G windows
    has none. G = 1: every row."""
    g, out = windows_per_clip, []
    cuts = np.flatnonzero(np.diff(episodes)) + 1
    for lo, hi in zip([0, *cuts], [*cuts, len(episodes)]):
        if hi - lo < g:
            continue
        first = np.arange(0, hi - lo - g + 1, g)
        out.append(lo + (first if first[-1] == hi - lo - g else np.append(first, hi - lo - g)))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


class ResidentSource:
    """This host's episodes of one or more data sets, decoded once into contiguous host arrays.

    `sources` are readers with the TFDS source's interface (`read(positions)`, `positions`, `spec`, `name`,
    `builder_dir`, `split`); `stats` one stats dict (or None) per source, as the loader takes them; `loader`
    the loader's spec of the same data (`seer_jax.data_specs.loader_spec`). Raises `NotResident` when the set
    outgrows `budget` while decoding.
    """

    def __init__(self, sources: list, weights: list[float], loader, batch_size: int, seed: int,
                 stats: list[dict | None], augment: bool = True, process_index: int = 0, process_count: int = 1,
                 budget: Budget | None = None, windows_per_clip: int = 1):
        from data_pipelines.loader import dataset_norms, normalizers, probabilities

        self.loader, self.sources, self.weights, self.stats = loader, sources, list(weights), stats
        self.batch_size, self.seed, self.augment = batch_size, seed, augment
        self.process_index, self.process_count = process_index, process_count
        self.window = loader.window
        self.size, self.gripper_width, self.language = loader.image_size, loader.gripper_width, loader.language
        self.budget = budget or Budget.measure()
        self.normalizers = normalizers(sources, loader.normalization, stats)
        self.probs = probabilities(sources, weights, stats)
        # the loader's norm-stats entries and iterator fingerprint of these data sets
        self.datasets = dataset_norms(sources, weights, self.probs, self.normalizers, stats, features=False)
        self.dataset_keys = [f"{s.name}:{s.builder_dir}:{s.split}" for s in sources]
        self.batch_index = 0
        self._host_arrays = self._host_fn = None
        self._decode()
        self._make_clips(windows_per_clip)

    def _decode(self) -> None:
        from data_pipelines.errors import DataError
        from data_pipelines.windows import window_starts

        S, L = self.size, self.window.length
        frame_bytes = 2 * S * S * 3 + 4 * (8 + 7 + 2)
        ids = {EMPTY: 0} if self.language == "instruction" else {self.language: 0}
        frames, states, actions, ep_len, ep_pos, ep_ds, windows, options = [], [], [], [], [], [], [], []
        self.counts = []
        total_items, read = sum(len(s) for s in self.sources), 0
        for ds, src in enumerate(self.sources):
            counts = {"dataset": src.name, "episodes": 0, "windows": 0, "filtered": {}, "skipped_bad": 0}
            for item in src.read(src.positions):
                read += 1
                traj = item.trajectory
                if traj is None:
                    if item.bad:
                        counts["skipped_bad"] += 1
                    else:
                        counts["filtered"][item.reason] = counts["filtered"].get(item.reason, 0) + 1
                    continue
                T = len(traj)
                views = np.zeros((T, 2, S, S, 3), np.uint8)
                for v, images in enumerate((traj.primary, traj.wrist)):
                    if images is None:  # no wrist camera: black, as the loader feeds it
                        continue
                    if images.shape[1:] != (S, S, 3):
                        raise traj.error(("primary", "wrist")[v], f"frames are {images.shape[1:]}, the model "
                                                                  f"takes ({S}, {S}, 3)")
                    views[:, v] = images
                state = traj.state
                if self.gripper_width:
                    if traj.fingers is None:
                        raise traj.error("fingers", "model.gripper_width needs two finger positions; this "
                                                    "dataset's standardize function gives none")
                    state = np.concatenate([state[:, :6], traj.fingers], axis=-1)
                starts = window_starts(T, self.window)
                frames.append(views)
                states.append(np.asarray(state, np.float32))
                actions.append(self.normalizers[ds](traj.action))
                windows.append(np.stack([np.full(len(starts), len(ep_len)), starts], axis=1))
                options += (_options(traj.language, starts, L, ids) if self.language == "instruction"
                            else [[0]] * len(starts))
                ep_len.append(T)
                ep_pos.append(int(item.pos))
                ep_ds.append(ds)
                counts["episodes"] += 1
                counts["windows"] += len(starts)
                if len(ep_len) == ESTIMATE_AFTER:  # extrapolated from the items read so far
                    self._place(sum(ep_len) * frame_bytes * total_items // read, estimate=True)
            self.counts.append(counts)
            if counts["episodes"] == 0:
                raise DataError(src.name, None, None, f"no usable episode ({counts['filtered']} filtered, "
                                                      f"{counts['skipped_bad']} bad)")
        ends = np.cumsum([c["windows"] for c in self.counts]).tolist()
        self.window_ranges = list(zip([0, *ends[:-1]], ends))
        lens = np.asarray(ep_len, np.int32)
        width = max(1, max(len(o) for o in options))
        opt = np.zeros((len(options), width), np.int32)
        num = np.zeros(len(options), np.int32)
        for i, o in enumerate(options):
            opt[i, :len(o)], num[i] = o, len(o)
        self.arrays = {
            "frames": np.concatenate(frames), "state": np.concatenate(states), "actions": np.concatenate(actions),
            "episode": np.repeat(np.arange(len(lens), dtype=np.int32), lens),
            "step": np.concatenate([np.arange(t, dtype=np.int32) for t in lens]),
            "ep_first": np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int32), "ep_len": lens,
            "windows": np.concatenate(windows).astype(np.int32), "options": opt, "num_options": num,
        }
        self.episode_positions, self.episode_dataset = np.asarray(ep_pos), np.asarray(ep_ds)
        self.instructions = [t for t, _ in sorted(ids.items(), key=lambda kv: kv[1])]
        self.nbytes = sum(a.nbytes for a in self.arrays.values())
        self.num_frames, self.num_windows = len(self.arrays["frames"]), len(self.arrays["windows"])
        self.placement = self._place(self.nbytes)

    def _make_clips(self, windows_per_clip: int) -> None:
        """The clips of G = `windows_per_clip` windows (`clip_rows`), per data set; a ValueError where a data set
        has none."""
        if windows_per_clip < 1 or self.batch_size % windows_per_clip:
            raise ValueError(f"data.windows_per_clip={windows_per_clip} must be >= 1 and divide the batch of "
                             f"{self.batch_size} windows")
        self.windows_per_clip = windows_per_clip
        clips, self.clip_ranges, n = [], [], 0
        for (lo, hi), counts in zip(self.window_ranges, self.counts):
            rows = clip_rows(self.arrays["windows"][lo:hi, 0], windows_per_clip) + lo
            if not len(rows):
                raise ValueError(f"data set {counts['dataset']}: no episode has data.windows_per_clip="
                                 f"{windows_per_clip} windows")
            clips.append(rows)
            self.clip_ranges.append((n, n + len(rows)))
            n += len(rows)
        self.clips = np.concatenate(clips).astype(np.int32)
        self.num_clips = len(self.clips)

    def device_arrays(self) -> dict:
        """The arrays the batch function reads (`gather`)."""
        return {**{k: self.arrays[k] for k in DEVICE_KEYS}, "clips": self.clips}

    def _place(self, nbytes: int, estimate: bool = False) -> str:
        """Where a set of `nbytes` goes ("device" or "host"); `NotResident` when it fits neither."""
        where = self.budget.placement(nbytes)
        if where is None:
            raise NotResident(f"the decoded set ({nbytes / 2**30:.2f} GB{', extrapolated' if estimate else ''}) "
                              f"exceeds the resident budget of {self.budget.describe()}")
        return where

    # ------------------------------------------------------------------------------------------ metadata
    @property
    def metadata(self) -> dict:
        """The loader's norm stats for the same data (save them with checkpoints), plus what was resident."""
        from data_pipelines.loader import batch_context
        from seer_contract.norm_stats import NormStats

        return NormStats("loader", self.datasets, loader={
            **batch_context(self),
            "resident": {"placement": self.placement, "bytes": int(self.nbytes), "frames": self.num_frames,
                         "windows": self.num_windows, "counts": self.counts}}).to_json()

    def fingerprint(self) -> dict:
        clip = {"windows_per_clip": self.windows_per_clip} if self.windows_per_clip > 1 else {}  # G = 1: as before
        return {"datasets": self.dataset_keys, "batch_size": self.batch_size, "seed": self.seed,
                "window": self.window.length, "process_index": self.process_index,
                "process_count": self.process_count, **clip}

    # ------------------------------------------------------------------------------------------ on disk
    SAVED = ("datasets", "dataset_keys", "probs", "counts", "window_ranges", "instructions", "size",
             "gripper_width", "language", "process_index", "process_count")

    def save(self, path: str, compress: bool = True) -> str:
        """The decoded set as one .npz (for machines without TensorFlow: `load` reads it back). `compress`
        deflates each array; without it, a stronger compressor over the whole file does better (xz)."""
        meta = {k: getattr(self, k) for k in self.SAVED}
        meta.update(datasets=[e.to_json() for e in self.datasets], probs=[float(p) for p in self.probs],
                    window=vars(self.window).copy(),
                    normalization=self.loader.normalization)
        write = np.savez_compressed if compress else np.savez
        write(path, **self.arrays, episode_positions=self.episode_positions, episode_dataset=self.episode_dataset,
              meta=np.asarray(json.dumps(meta)))
        return path

    @classmethod
    def load(cls, path: str, loader, batch_size: int, seed: int, augment: bool = True,
             budget: Budget | None = None, windows_per_clip: int = 1,
             weights: list[float] | None = None) -> "ResidentSource":
        """A set written by `save`, for the loader spec `loader` (its window, image size, normalisation and
        language must be the saved ones). `weights`, one per saved data set, re-weight its mixture as
        `data.weights` would have (`reweigh`); 0 leaves a data set out of the batches."""
        from seer_contract.norm_stats import DatasetNorm

        with np.load(path) as z:
            files = {k: z[k] for k in z.files}
        meta = json.loads(str(files.pop("meta")))
        self = cls.__new__(cls)
        window = loader.window
        want = {"window": vars(window), "size": loader.image_size, "gripper_width": loader.gripper_width,
                "language": loader.language, "normalization": loader.normalization}
        diff = {k: (meta[k], v) for k, v in want.items() if meta[k] != v}
        if diff:
            raise ValueError(f"{path} was decoded for another config: " + ", ".join(
                f"{k} {a!r} there, {b!r} here" for k, (a, b) in diff.items()))
        for k in cls.SAVED:
            setattr(self, k, meta[k])
        self.datasets = tuple(DatasetNorm.from_json(e) for e in meta["datasets"])
        self.probs = np.asarray(meta["probs"])
        if weights is not None:
            self.reweigh(weights)
        self.window_ranges = [tuple(r) for r in self.window_ranges]
        self.loader, self.window, self.batch_size, self.seed, self.augment = loader, window, batch_size, seed, augment
        self.episode_positions, self.episode_dataset = files.pop("episode_positions"), files.pop("episode_dataset")
        self.arrays = files
        self.nbytes = sum(a.nbytes for a in files.values())
        self.num_frames, self.num_windows = len(files["frames"]), len(files["windows"])
        self.budget = budget or Budget.measure()
        self.placement = self._place(self.nbytes)
        self.batch_index, self._host_arrays, self._host_fn = 0, None, None
        self._make_clips(windows_per_clip)
        return self

    def reweigh(self, weights: list[float]) -> None:
        """New mixture weights, one per data set: each probability becomes p_i w_i / w'_i, normalised, where w'
        are the weights the probabilities were made with (`mixture_probabilities`: p_i is proportional to
        w'_i N_i, so the result is what these weights give from the start); the norm-stats entries follow."""
        from data_pipelines.mixtures import mixture_probabilities

        old = [e.weight for e in self.datasets]
        if len(weights) != len(old):
            raise ValueError(f"{len(weights)} weights for the {len(old)} data sets of this set: "
                             + ", ".join(self.dataset_keys))
        sizes = [p / w if w else 0.0 for p, w in zip(self.probs, old)]
        if any(w and not s for w, s in zip(weights, sizes)):
            raise ValueError(f"weights {list(weights)}: a data set saved with weight 0 has no known size")
        self.probs = np.asarray(mixture_probabilities([float(w) for w in weights], sizes))
        self.datasets = tuple(replace(e, weight=float(w), probability=float(p))
                              for e, w, p in zip(self.datasets, weights, self.probs))

    def window_id(self, dataset: int, position: int, start: int) -> int:
        """The row of `windows` of episode `position` (its split position) of data set `dataset` at `start`."""
        (e,) = np.flatnonzero((self.episode_positions == position) & (self.episode_dataset == dataset))
        (w,) = np.flatnonzero((self.arrays["windows"][:, 0] == e) & (self.arrays["windows"][:, 1] == start))
        return int(w)

    def spec(self, cfg) -> BatchSpec:
        """The batch function's static shape for `cfg`'s train step (its grad_accum micro-batches)."""
        return _batch_spec(self, cfg.train.grad_accum)

    # ------------------------------------------------------------------------------------------ sampling
    def advance(self) -> np.ndarray:
        """The next batch's [index, epoch, offset in the epoch of its first clip] (int32), consumed."""
        i, per = self.batch_index, self.batch_size // self.windows_per_clip
        self.batch_index += 1
        n = self.num_clips
        return np.asarray([i, i * per // n, i * per % n], np.int32)

    def state(self) -> dict:
        return {"format": STATE_FORMAT, "fingerprint": self.fingerprint(), "batch_index": self.batch_index}

    def restore(self, state: dict) -> None:
        if state.get("format") != STATE_FORMAT:
            raise ValueError(f"the saved data position (format {state.get('format')!r}) is not a resident set's: "
                             f"it was saved by the TFDS loader; resume with data.resident=off")
        mine = self.fingerprint()
        if state["fingerprint"] != mine:
            raise ValueError(f"resident data state was saved for {state['fingerprint']}, this set is {mine}")
        self.batch_index = int(state["batch_index"])

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        """The next per-host batch in the loader's schema (numpy, instruction strings), gathered on the CPU:
        what `GlobalBatches` takes (validation, host placement)."""
        if self._host_fn is None:
            try:
                where = jax.devices("cpu")[0]
            except RuntimeError:
                where = jax.local_devices()[0]
            self._host_arrays = jax.device_put(self.device_arrays(), where)
            spec = _batch_spec(self, 1)

            def host_fn(a, i):
                clip, offsets, lang_u, jitter = draw(spec, i)
                return gather(a, clip, offsets, lang_u, spec, jitter)

            self._host_fn = jax.jit(host_fn)
        batch = jax.device_get(self._host_fn(self._host_arrays, self.advance()))
        batch["instruction"] = np.asarray(self.instructions, dtype=str)[batch.pop("instruction_id")]
        return batch

    def global_batches(self, cfg, mesh, tokenize):
        """The train loop's batches: gathered on the devices (`ResidentBatches`), or for a set in host memory
        on the CPU and sent like the loader's (`GlobalBatches`)."""
        if self.placement == "device":
            return ResidentBatches(self, cfg, mesh, tokenize)
        from seer_jax.train.data import GlobalBatches

        return GlobalBatches(self, cfg, mesh, tokenize)

    def close(self) -> None:
        self.arrays, self._host_arrays, self._host_fn = {}, None, None


def open_resident(cfg, split: str, batch_size: int, process_index: int, process_count: int, seed: int,
                  stats: list | None = None, augment: bool = True, stats_split: str = "train",
                  budget: Budget | None = None) -> ResidentSource:
    """The resident set of `cfg`'s data sets (this host's share of `split`); `NotResident` says why not."""
    from data_pipelines.loader import source_stats, tfds_sources
    from seer_jax.data_specs import loader_spec

    blocker = config_blocker(cfg)
    if blocker:
        raise NotResident(blocker)
    spec = loader_spec(cfg)
    sources = tfds_sources(spec, split, process_index, process_count)
    stats = source_stats(sources, spec, stats_split, stats)
    return ResidentSource(sources, [w for _, w in spec.datasets], spec, batch_size, seed, stats, augment,
                          process_index, process_count, budget, cfg.data.windows_per_clip)


def resident_source(cfg, split: str, batch_size: int, process_index: int, process_count: int, seed: int,
                    stats: list | None = None, **kwargs) -> ResidentSource | None:
    """The resident set `data.resident` selects for `split`, or None for the TFDS loader (said why, for
    "auto"); "on" raises a ValueError when the set cannot be resident."""
    mode = cfg.data.resident
    if mode == "off":
        return None
    try:
        src = open_resident(cfg, split, batch_size, process_index, process_count, seed, stats, **kwargs)
    except NotResident as e:
        if mode == "on":
            raise ValueError(f"data.resident=on, but {e}; set data.resident=auto or off (the TFDS loader)") from None
        if process_index == 0:
            print(f"data.resident=auto: {split!r} is read by the TFDS loader: {e}", flush=True)
        return None
    if process_index == 0:
        clips = f", {src.num_clips} clips of {src.windows_per_clip}" if src.windows_per_clip > 1 else ""
        print(f"data.resident: {split!r} held in {src.placement} memory: {src.num_frames} frames, "
              f"{src.num_windows} windows{clips}, {src.nbytes / 2**20:.1f} MiB", flush=True)
    return src


# ---------------------------------------------------------------------------------------------- in jit
def _mix32(x):
    """A 32-bit integer hash (xorshift-multiply finaliser) of uint32 arrays."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def shuffle_index(x, epoch, words: tuple[int, int], n: int, rounds: int = SHUFFLE_ROUNDS):
    """The position in epoch `epoch`'s permutation of [0, n) of element `x` (uint32 arrays), a swap-or-not
    shuffle: every round pairs x with (K - x) mod n and swaps the pair when a hash of (round key, the pair's
    larger member) says so, so each round, and their composition, is a bijection of [0, n)."""
    if not 0 < n < 2**31:
        raise ValueError(f"the shuffle takes 1 <= n < 2**31 windows, got {n}")
    x, epoch = x.astype(jnp.uint32), epoch.astype(jnp.uint32)
    nn = jnp.uint32(n)
    w0, w1 = jnp.uint32(words[0]), jnp.uint32(words[1])
    for r in range(rounds):
        salt = _mix32(w0 ^ _mix32(epoch * jnp.uint32(rounds) + jnp.uint32(r)))
        k = _mix32(salt ^ w1) % nn
        partner = (k + nn - x) % nn
        flip = (_mix32(salt ^ jnp.maximum(x, partner)) & jnp.uint32(1)) == 1
        x = jnp.where(flip, partner, x)
    return x


@dataclass(frozen=True)
class BatchSpec:
    """The static shape of a resident batch function."""

    batch: int  # this host's windows per step
    accum: int
    windows_per_clip: int  # G
    length: int  # L frames
    supervised: int  # K'
    chunk: int  # A
    size: int  # S
    pads: tuple[int, int]
    per_frame: bool
    augment: bool
    color_jitter: bool
    seed: int
    process_index: int
    clip_ranges: tuple[tuple[int, int], ...]  # per data set, its rows of `clips`
    probs: tuple[float, ...]
    words: tuple[int, int]


def draw(spec: BatchSpec, batch_index):
    """(clips (C,) int32, offsets (C, G + L - 1, 2, 2) int32, lang_u (B,) float32, jitter (C, G + L - 1, 2, 4)
    float32 or None) of batch `batch_index`, C = B / G clips (G = 1: windows): data[0] = batch index, data[1:] =
    (epoch, offset in it) of its first clip. jitter: `augment.jitter_colors`' parameters per clip frame and view,
    drawn from `augment.JITTER_RANGES` (None without colour jitter)."""
    B, G = spec.batch, spec.windows_per_clip
    C, F = B // G, G + spec.length - 1
    key = jax.random.fold_in(jax.random.fold_in(jax.random.key(spec.seed), spec.process_index), batch_index[0])
    k_win, k_ds, k_lang, *k_views = jax.random.split(key, 5)
    if len(spec.clip_ranges) == 1:
        n = spec.clip_ranges[0][1]
        o = batch_index[2] + jnp.arange(C, dtype=jnp.int32)
        clip = shuffle_index(o % n, batch_index[1] + o // n, spec.words, n).astype(jnp.int32)
    else:
        lo = jnp.asarray([a for a, _ in spec.clip_ranges], jnp.int32)
        size = jnp.asarray([b - a for a, b in spec.clip_ranges], jnp.int32)
        ds = jax.random.choice(k_ds, len(spec.probs), (C,), p=jnp.asarray(spec.probs, jnp.float32))
        clip = lo[ds] + jax.random.randint(k_win, (C,), 0, size[ds])
    per = F if spec.per_frame else 1
    views = []
    for v, pad in enumerate(spec.pads):
        if spec.augment and pad > 0:  # the loader's range, {1, ..., 2 pad}
            views.append(jax.random.randint(k_views[v], (C, per, 2), 1, 2 * pad + 1, jnp.int32))
        else:
            views.append(jnp.full((C, per, 2), pad, jnp.int32))
    offsets = jnp.broadcast_to(jnp.stack(views, axis=2), (C, F, 2, 2))
    jitter = None
    if spec.augment and spec.color_jitter:  # a stream beside the five split keys: the other draws stay the same
        lo, hi = (jnp.asarray([r[i] for r in aug.JITTER_RANGES], jnp.float32) for i in (0, 1))
        u = jax.random.uniform(jax.random.fold_in(key, 5), (C, per, 2, len(aug.JITTER_RANGES)))
        jitter = jnp.broadcast_to(lo + (hi - lo) * u, (C, F, 2, len(aug.JITTER_RANGES)))
    return clip, offsets, jax.random.uniform(k_lang, (B,)), jitter


def shift_crop(frames, offsets, pads: tuple[int, int]):
    """(B, F, 2, S, S, 3) frames, each view edge-padded by its pad and cropped to S x S at `offsets` (B, F, 2,
    2): top-left corner in the padded frame (`augment.shift_crops` on `augment.pad_edge` frames)."""
    S = frames.shape[-2]
    out = []
    for v, pad in enumerate(pads):
        x = frames[:, :, v]
        if pad == 0:
            out.append(x)
            continue
        padded = jnp.pad(x, ((0, 0), (0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
        crop = lambda img, o: jax.lax.dynamic_slice(img, (o[0], o[1], 0), (S, S, 3))  # noqa: E731
        out.append(jax.vmap(jax.vmap(crop))(padded, offsets[:, :, v]))
    return jnp.stack(out, axis=2)


def gather(arrays: dict, clip, offsets, lang_u, spec: BatchSpec, jitter=None) -> dict:
    """The per-host batch (B, ...) of the windows of clips `clip` with the loader's window, padding and
    language rules; `instruction_id` indexes the set's instructions, `episode_step` is the window's start.
    Frames: "frames" (B, L, ...) at G = 1, else "clip_frames" (B / G, G + L - 1, ...), shifted at `offsets`,
    then colour-jittered with `jitter` (B / G, G + L - 1, 2, 4) unless it is None."""
    L, kp, A, G = spec.length, spec.supervised, spec.chunk, spec.windows_per_clip
    win = (arrays["clips"][clip][:, None] + jnp.arange(G)).reshape(-1)
    ep, start = arrays["windows"][win, 0], arrays["windows"][win, 1]
    first, T = arrays["ep_first"][ep], arrays["ep_len"][ep]
    raw = start[:, None] + jnp.arange(L)
    fid = first[:, None] + jnp.minimum(raw, T[:, None] - 1)
    raw_a = start[:, None, None] + jnp.arange(kp)[:, None] + jnp.arange(A)[None, :]
    action_mask = raw_a < T[:, None, None]
    acts = arrays["actions"][first[:, None, None] + jnp.minimum(raw_a, T[:, None, None] - 1)]
    acts = jnp.concatenate([jnp.where(action_mask[..., None], acts[..., :6], 0.0), acts[..., 6:]], axis=-1)
    # a clip's G + L - 1 frames from its first window's start, padded as a window's
    c_first, c_T, c_start = first[::G, None], T[::G, None], start[::G, None]
    frames = arrays["frames"][c_first + jnp.minimum(c_start + jnp.arange(G + L - 1), c_T - 1)]
    if spec.augment and any(spec.pads):
        frames = shift_crop(frames, offsets, spec.pads)
    if jitter is not None:
        S = frames.shape[-2]
        frames = aug.jitter_colors(frames.reshape(-1, S, S, 3), jitter.reshape(-1, jitter.shape[-1]),
                                   xp=jnp).reshape(frames.shape)
    n = arrays["num_options"][win]
    pick = jnp.clip(jnp.floor(lang_u * n).astype(jnp.int32), 0, jnp.maximum(n - 1, 0))
    inst = jnp.where(n > 0, jnp.take_along_axis(arrays["options"][win], pick[:, None], axis=1)[:, 0], 0)
    return {FRAMES if G == 1 else CLIP_FRAMES: frames, "frame_mask": raw < T[:, None], "state": arrays["state"][fid],
            "actions": acts, "action_mask": action_mask, "instruction_id": inst, "episode_step": start}


def step_batch(arrays: dict, batch_index, spec: BatchSpec, windows=None) -> dict:
    """The train step's (accum, micro, ...) batch of `batch_index` ([index, epoch, offset] int32): the keys of
    `GlobalBatches`, instruction tokens from `arrays["tokens"]`. `windows` = (clip rows, offsets, lang_u, jitter)
    replaces the draw."""
    clip, offsets, lang_u, jitter = draw(spec, batch_index) if windows is None else windows
    b = gather(arrays, clip, offsets, lang_u, spec, jitter)
    b["text_tokens"] = arrays["tokens"][b.pop("instruction_id")]
    del b["episode_step"]
    return {k: v.reshape(spec.accum, v.shape[0] // spec.accum, *v.shape[1:]) for k, v in b.items()}


def _batch_spec(source, accum: int) -> BatchSpec:
    a = source.loader.augment
    words = tuple(int(w) for w in np.random.default_rng([source.seed, source.process_index, 7]).integers(
        0, 2**32, 2, dtype=np.uint64))
    return BatchSpec(source.batch_size, accum, source.windows_per_clip, source.window.length,
                     source.window.supervised, source.window.chunk, source.size, tuple(a.pads),
                     a.shift_mode == "per_frame", source.augment, a.color_jitter, source.seed, source.process_index,
                     tuple(source.clip_ranges),
                     tuple(float(p) for p in source.probs), words)


# ---------------------------------------------------------------------------------------------- batches
DEVICE_KEYS = ("frames", "state", "actions", "ep_first", "ep_len", "windows", "options", "num_options")


class ResidentBatches:
    """Global train-step batches of a `ResidentSource` on the devices (the `GlobalBatches` interface: next,
    state, restore, source), each made by one jitted call; `fuse` makes it part of the train step's call.
    The sampler's position is the source's."""

    def __init__(self, source: "ResidentSource", cfg, mesh, tokenize):
        from seer_jax import parallel
        from seer_jax.train.step import batch_shardings

        self.source, self.cfg, self.mesh = source, cfg, mesh
        self.spec = source.spec(cfg)
        tokens = np.asarray(tokenize(np.asarray(source.instructions)), np.int32)
        host = {**source.device_arrays(), "tokens": tokens}
        self.arrays = jax.device_put(host, parallel.replicated(mesh))
        self._shardings = batch_shardings(mesh)
        self._make = jax.jit(lambda arrays, i: step_batch(arrays, i, self.spec), out_shardings=self._shardings)

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        return self._make(self.arrays, self.source.advance())

    def windows_batch(self, rows, offsets=None, lang_u=None, jitter=None) -> dict:
        """The step batch of the given rows of `clips` (B / G of them; at G = 1 the window rows), (B / G, G + L - 1,
        2, 2) shift offsets (default: the centre, no shift), (B,) instruction draws in [0, 1) (default 0) and
        (B / G, G + L - 1, 2, 4) colour-jitter parameters (default: none): tests and inspection."""
        s = self.spec
        rows = np.asarray(rows, np.int32)
        if offsets is None:
            offsets = np.broadcast_to(np.asarray(s.pads, np.int32)[None, None, :, None],
                                      (len(rows), s.windows_per_clip + s.length - 1, 2, 2))
        lang_u = (np.zeros(len(rows) * s.windows_per_clip, np.float32) if lang_u is None
                  else np.asarray(lang_u, np.float32))
        fn = jax.jit(lambda a, w: step_batch(a, None, s, w), out_shardings=self._shardings)
        jitter = None if jitter is None else np.asarray(jitter, np.float32)
        return fn(self.arrays, (rows, np.asarray(offsets, np.int32), lang_u, jitter))

    def fuse(self, train_step, state_shardings):
        """(step(state, inputs) -> (state, metrics), inputs iterator): one jitted call gathers the batch and
        runs `train_step` (a jitted step(state, batch)) on it."""
        from seer_jax import parallel

        fused = jax.jit(lambda state, arrays, i: train_step(state, step_batch(arrays, i, self.spec)),
                        out_shardings=(state_shardings, parallel.replicated(self.mesh)), donate_argnums=(0,))
        return (lambda state, i: fused(state, self.arrays, i)), _Positions(self.source)

    def state(self) -> dict:
        return self.source.state()

    def restore(self, state: dict) -> None:
        self.source.restore(state)


class _Positions:
    """The batch inputs ([index, epoch, offset]) of a fused step, advancing the source's position."""

    def __init__(self, source):
        self.source = source

    def __iter__(self):
        return self

    def __next__(self) -> np.ndarray:
        return self.source.advance()
