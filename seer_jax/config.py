"""One config tree of frozen dataclasses, and the named presets.

A `Config` holds `model`, `data`, `train` and `eval` parts. Presets are plain values built from two model
shapes (`seer`, `seer_large`, plus small CPU shapes) and the benchmark recipes of the reference (its
section 0). `override(cfg, ["train.lr=3e-4", "model.seq_len=7"])` changes fields by dotted path, and
`to_dict`/`from_dict` round-trip a config through JSON, so a run can be reproduced from its saved file.

The field annotations are the schema: an override's text is parsed by its field's annotation
(`parse_value`), and every enumerated field is a `Literal` whose choices are checked, one place for all of
them, whenever a section is built (from a preset, an override, a saved file or code).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
from dataclasses import dataclass, field, replace
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

from data_pipelines.assembly import Assembly
from data_pipelines.augment import ShiftMode
from seer_contract.norm_stats import Normalization

# CLIP image statistics: the reference normalises every frame with them (not ImageNet's).
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

# The choices of the enumerated fields (each field's comment says what they do). `Encoder`: the encoder
# modules of the parameter tree; the paper's recipes keep both frozen (pretrained MAE and CLIP), and
# `train.train_encoders` names those a run trains instead.
Encoder = Literal["vision_encoder", "text_encoder"]
TextEncoder = Literal["clip", "bag_of_tokens"]
VisionGelu = Literal["exact", "tanh"]
AttentionImpl = Literal["xla", "cudnn"]
Dtype = Literal["float32", "bfloat16", "float16"]
Resident = Literal["auto", "on", "off"]
Phase = Literal["pretrain", "finetune"]
Precision = Literal["bf16", "fp32"]
LiberoSuite = Literal["libero_10", "libero_90", "libero_spatial", "libero_object", "libero_goal"]
Suite = Literal["playtable", "calvin", LiberoSuite, "real"]

ENCODERS: tuple[str, ...] = get_args(Encoder)
VISION_GELU = {"exact": "gelu", "tanh": "gelu_tanh"}  # model.vision_gelu -> layers.ACTIVATIONS name


@dataclass(frozen=True)
class ModelConfig:
    """Architecture. Names follow the paper: K history, Q latents, No [FRS] tokens per view, A chunk."""

    hidden_dim: int = 384  # D
    num_layers: int = 24
    num_heads: int = 12
    num_resampler_query: int = 6  # Q
    num_obs_token_per_image: int = 9  # No, a perfect square
    action_pred_steps: int = 3  # A
    seq_len: int = 10  # K
    image_size: int = 224
    patch_size: int = 16
    gripper_width: bool = False  # state 8-d (two finger positions) instead of 7-d (binary gripper)
    dropout: float = 0.1  # GPT-2: embeddings, attention output, MLP output
    attn_dropout: float = 0.1  # GPT-2: attention probabilities; 0 lets the fused (cuDNN) attention kernel run
    # Mask flags (reference section 1.2). Pretraining presets set them; fine-tuning and eval do not.
    atten_goal: int = 0
    atten_goal_state: bool = False
    atten_only_obs: bool = False
    attn_robot_proprio_state: bool = False
    mask_l_obs_ratio: float = 0.0
    inv_sees_frs: bool = True  # rule 3; False is the paper's ablation "[INV] does not attend [FRS]"
    # Vision encoder: MAE ViT (ViT-B/16 in the paper presets).
    vit_width: int = 768
    vit_depth: int = 12
    vit_heads: int = 12
    vit_mlp_ratio: int = 4
    # Text encoder: the CLIP ViT-B/32 text tower ("clip"), or "bag_of_tokens": the mean of learned embeddings
    # (text_embed_dim wide) of the instruction's CLIP BPE tokens, for training without pretrained CLIP weights.
    text_encoder: TextEncoder = "clip"
    text_vocab_size: int = 49408
    text_context: int = 77
    text_width: int = 512
    text_layers: int = 12
    text_heads: int = 8
    text_embed_dim: int = 512
    # Perceiver resampler.
    resampler_depth: int = 3
    resampler_heads: int = 8
    resampler_dim_head: int = 64
    resampler_ff_mult: int = 4
    # Foresight (image) decoder.
    decoder_depth: int = 2
    decoder_heads: int = 16
    decoder_mlp_ratio: int = 4
    # Numerics: the frozen MAE runs in `vision_dtype`; the rest computes in `compute_dtype`, params fp32.
    vision_dtype: Dtype = "bfloat16"
    # The frozen MAE's projection matmuls in FP8 (e4m3, per-tensor dynamic scales; `model.vit`); its
    # features then differ from `vision_dtype`'s by the tolerance in tests/model/test_fp8.py. Whether it pays
    # depends on the card and the XLA version (measurements: experiments/results/perf.md).
    vision_fp8: bool = False
    # The frozen MAE's GELU: "exact" (erf, as the MAE was trained) or "tanh" (its cheaper approximation,
    # features within the tolerance in tests/model/test_vision_gelu.py; measurements:
    # experiments/results/perf.md).
    vision_gelu: VisionGelu = "exact"
    compute_dtype: Dtype = "float32"
    attention_impl: AttentionImpl = "xla"  # the jax.nn.dot_product_attention implementation
    # Recompute each backbone and foresight-decoder block in the backward pass instead of keeping its
    # activations: less memory (seer_large at B=64), more compute. Same values and gradients.
    remat: bool = False

    def __post_init__(self):
        check_choices(self)
        no = self.num_obs_token_per_image
        if no and math.isqrt(no) ** 2 != no:
            raise ValueError(f"num_obs_token_per_image={no} must be a perfect square (foresight grid)")
        if self.image_size % self.patch_size:
            raise ValueError(f"image_size {self.image_size} is not a multiple of patch_size {self.patch_size}")
        if self.hidden_dim % self.num_heads:
            raise ValueError(f"hidden_dim {self.hidden_dim} not divisible by num_heads {self.num_heads}")
        if self.hidden_dim % self.decoder_heads:
            raise ValueError(f"hidden_dim {self.hidden_dim} not divisible by decoder_heads {self.decoder_heads}")
        if self.atten_goal >= self.seq_len:
            raise ValueError(f"atten_goal {self.atten_goal} must be < seq_len {self.seq_len}")

    @property
    def state_dim(self) -> int:
        return 8 if self.gripper_width else 7

    @property
    def num_patches(self) -> int:
        return (self.image_size // self.patch_size) ** 2

    @property
    def patch_dim(self) -> int:
        return 3 * self.patch_size**2

    @property
    def supervised_steps(self) -> int:
        """K' = K - atten_goal: the timesteps that carry losses."""
        return self.seq_len - self.atten_goal


@dataclass(frozen=True)
class DataConfig:
    """What a training window holds and how frames are processed (owned by `data_pipelines`)."""

    datasets: tuple[str, ...] = ()  # builder names or directories
    data_dir: str | None = None
    weights: tuple[float, ...] = ()  # mixture weights, one per dataset (empty: uniform over windows)
    mixture: str | None = None  # a named mixture from data_pipelines.mixtures
    window: int = 13  # frames loaded per sample (K + n for fine-tuning, K for LIBERO/DROID pretraining)
    future_steps: int = 3  # n: foresight target is frame t + n
    goal_offset: int = 4  # goal state at t + 4 for language-free pretraining
    rgb_pad: int = 10  # random-shift pad, static view
    gripper_pad: int = 4  # random-shift pad, wrist view
    shift_mode: ShiftMode = "per_frame"  # a shift per frame (reference) or one per window
    crop_scale: float = 0.0  # optional Octo-style random resized crop (0 = off)
    color_jitter: bool = False
    normalization: Normalization = "fixed"  # "fixed": the reference scaling
    pad_mask: bool = True  # mask window steps past the episode end (off reproduces the reference)
    language: str = "instruction"  # "instruction", or a constant text such as "no lang"
    skip_bad: bool = False  # skip bad episodes (counted, reported) instead of stopping
    # Frozen-feature mode: read precomputed MAE features and foresight frames from this directory
    # (`seer-jax data precompute-features`) instead of decoding pixels; no pixel augmentation.
    features_dir: str | None = None
    features_check_encoder: bool = True  # refuse a store computed by another encoder (config or weights)
    shuffle_buffer: int = 10_000
    num_parallel_reads: int = 8
    # Who writes a batch's random-shift crops: "processes" (worker processes over shared memory,
    # `data_pipelines.assembly`; Linux), "threads" (one interpreter lock), or "auto" (processes where
    # the platform has memfd_create, else threads). Same batches either way.
    assembly: Assembly = "auto"
    # Train from a copy of the decoded data set on the devices (or in host memory), windows and augmentation
    # gathered inside the jitted step (`seer_jax.train.resident`): "on", "off" (the TFDS loader), or "auto"
    # (resident when the config allows it and the set fits the memory budget).
    resident: Resident = "auto"
    # G: draw a batch as clips of G windows of one episode starting at consecutive steps (G + L - 1 frames),
    # each frame encoded by the vision encoder once for all the windows holding it, and shifted alike in them
    # (`seer_contract.batch`). 1: separate windows. G > 1 needs the resident data path and per-frame shifts.
    windows_per_clip: int = 1
    seed: int = 42

    def __post_init__(self):
        check_choices(self)
        if self.windows_per_clip < 1:
            raise ValueError(f"data.windows_per_clip={self.windows_per_clip} must be >= 1 (1: separate windows)")


@dataclass(frozen=True)
class TrainConfig:
    phase: Phase = "finetune"
    lr: float = 1e-3
    warmup_steps: int = 1000
    total_steps: int = 20_000
    batch_size: int = 512  # global, per optimizer step
    grad_accum: int = 1
    weight_decay: float = 1e-4
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    grad_clip: float = 0.1
    clip_per_microbatch: bool = False  # True reproduces the reference (clips each micro-batch)
    flat_optimizer: bool = False  # the update over one raveled vector of all trainable tensors (optax.flatten)
    precision: Precision = "bf16"  # "bf16": bf16 compute with fp32 master weights
    arm_weight: float = 1.0
    gripper_weight: float = 0.01
    image_weight: float = 0.1  # reference 0.1 on the view mean; the paper's alpha is 0.5
    loss_action: bool = True
    loss_image: bool = True
    init_from: str | None = None  # a pretraining checkpoint for fine-tuning
    # Encoders (of ENCODERS) the optimizer trains; the others stay frozen, and a frozen encoder must hold
    # loaded weights (`init_from`: converted MAE/CLIP or a run of ours) unless `allow_random_frozen`.
    train_encoders: tuple[Encoder, ...] = ()
    allow_random_frozen: bool = False
    # The trained encoders' learning rate as a fraction of `lr` (their updates scaled, weight decay included).
    encoder_lr_scale: float = 1.0
    reset_action_token: bool = False
    reset_obs_token: bool = False
    mesh_data: int = -1  # -1: all devices not used by fsdp
    mesh_fsdp: int = 1
    checkpoint_every: int = 1000
    keep_last: int = 3
    keep_every: int = 0  # also keep every M-th step (0 = off)
    eval_every: int = 0
    log_every: int = 10
    seed: int = 42

    def __post_init__(self):
        check_choices(self)
        if self.encoder_lr_scale <= 0:
            raise ValueError(f"encoder_lr_scale must be > 0, got {self.encoder_lr_scale}")

    @property
    def frozen_encoders(self) -> tuple[str, ...]:
        """The encoder modules held out of the optimizer."""
        return tuple(e for e in ENCODERS if e not in self.train_encoders)


@dataclass(frozen=True)
class EvalConfig:
    """How a run is evaluated. `suite` names its benchmark ("real": a robot, no simulated suite). The eval
    command of that suite, given the run's checkpoint, takes its defaults from here where no flag is given
    (`eval sim`: the playtable's variant, chains, num_envs, max_steps; `eval calvin`: chains, max_steps;
    `eval libero`: the LIBERO suite, max_steps), and the suite's protocol for a checkpoint of another suite.
    The execution mode (temporal ensembling) is the policy's wherever it runs (`seer_jax.policy`)."""

    suite: Suite = "playtable"
    variant: str = "D"  # playtable: the held-out scene variant(s) (A-D, R<seed>, ranges R0-R7)
    chains: int = 1000  # playtable and CALVIN: 5-task chains
    num_envs: int = 256  # playtable: worlds stepped together
    max_steps: int = 360  # per subtask (playtable, CALVIN) or per episode (LIBERO: 600)
    temporal_ensembling: bool = False  # CALVIN: first action of the chunk; LIBERO/real: ensembling
    ensembling_temp: float = 0.01

    def __post_init__(self):
        check_choices(self)


@dataclass(frozen=True)
class Config:
    name: str = "seer"
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)


# --------------------------------------------------------------------------------------------------
# The schema: the field annotations parse overrides and name the choices of the enumerated fields.

BOOLEAN_WORDS = (("true", "false"), ("1", "0"), ("yes", "no"), ("on", "off"))


@functools.cache
def field_types(cls: type) -> dict[str, Any]:
    """{field: annotation} of a config dataclass, evaluated (the module's annotations are strings)."""
    hints = get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


@functools.cache
def _section_names() -> dict[type, str]:
    """{section class: its name in Config}, e.g. {ModelConfig: "model"}."""
    return {hint: name for name, hint in field_types(Config).items() if dataclasses.is_dataclass(hint)}


def _optional_of(hint: Any) -> Any:
    """X of an annotation `X | None`; None for any other annotation."""
    if get_origin(hint) in (Union, types.UnionType):
        (inner,) = [a for a in get_args(hint) if a is not type(None)]
        return inner
    return None


def _check_choice(value: Any, hint: Any, where: str) -> None:
    if get_origin(hint) is Literal and value not in get_args(hint):
        raise ValueError(f"{where}={value!r} is not one of {', '.join(map(repr, get_args(hint)))}")
    if get_origin(hint) is tuple:
        for i, item in enumerate(value):
            _check_choice(item, get_args(hint)[0], f"{where}[{i}]")
    if _optional_of(hint) is not None and value is not None:
        _check_choice(value, _optional_of(hint), where)


def check_choices(part) -> None:
    """Every `Literal` field of a config section (a tuple's items and a set `X | None` included) holds one of
    its choices, else a one-line ValueError `section.field='value' is not one of 'a', 'b'`. Each section's
    `__post_init__` calls it, so presets, overrides, saved configs and code are checked alike."""
    section = _section_names()[type(part)]
    for name, hint in field_types(type(part)).items():
        _check_choice(getattr(part, name), hint, f"{section}.{name}")


def _parse(text: str, hint: Any) -> Any:
    optional = _optional_of(hint)
    if optional is not None:
        return None if text.lower() == "none" else _parse(text, optional)
    if get_origin(hint) is tuple:
        return tuple(_parse(item, get_args(hint)[0]) for item in text.split(",") if item)
    if get_origin(hint) is Literal:
        return text  # its choices are checked when the section is built (check_choices)
    if hint is bool:
        for true, false in BOOLEAN_WORDS:
            if text.lower() in (true, false):
                return text.lower() == true
        raise ValueError(text)
    if hint in (int, float, str):
        return hint(text)
    raise TypeError(f"config fields of type {hint} have no override parser")


def _describe(hint: Any) -> str:
    if _optional_of(hint) is not None:
        return f"{_describe(_optional_of(hint))} or none"
    if get_origin(hint) is tuple:
        return f"comma-separated {_describe(get_args(hint)[0])} values"
    if hint is bool:
        return "a boolean (" + ", ".join(f"{t}/{f}" for t, f in BOOLEAN_WORDS) + ")"
    return hint.__name__


def parse_value(text: str, hint: Any, where: str) -> Any:
    """The value of an override's text for a field annotated `hint`: `int`, `float` and `str` as Python reads
    them; `bool` from true/false, 1/0, yes/no, on/off (any case); `X | None` from `none` or X's text;
    `tuple[X, ...]` from comma-separated X texts (empty items dropped: `train.train_encoders=` is ()); a
    `Literal` choice as the text, which `check_choices` checks when the section is built. A text that does
    not parse is a one-line ValueError `where: expected TYPE, got 'TEXT'`."""
    try:
        return _parse(text, hint)
    except ValueError:
        raise ValueError(f"{where}: expected {_describe(hint)}, got {text!r}") from None


# --------------------------------------------------------------------------------------------------
# Model shapes.

SEER = ModelConfig()
SEER_LARGE = ModelConfig(hidden_dim=1024, num_heads=16, num_resampler_query=16, num_obs_token_per_image=16)
# CPU shapes: every module is present, with small widths and images.
TINY = ModelConfig(
    hidden_dim=32, num_layers=2, num_heads=2, num_resampler_query=2, num_obs_token_per_image=4,
    seq_len=4, image_size=32, patch_size=8, dropout=0.1,
    vit_width=32, vit_depth=1, vit_heads=2, text_width=32, text_layers=1, text_heads=2, text_embed_dim=32,
    resampler_depth=1, resampler_heads=2, resampler_dim_head=16, decoder_depth=1, decoder_heads=2,
    vision_dtype="float32",
)
SMALL = ModelConfig(
    hidden_dim=128, num_layers=4, num_heads=4, num_resampler_query=4, num_obs_token_per_image=4,
    seq_len=6, image_size=64, patch_size=16,
    vit_width=128, vit_depth=2, vit_heads=4, text_encoder="bag_of_tokens", text_width=64, text_layers=2, text_heads=2,
    text_embed_dim=64,
    resampler_depth=2, resampler_heads=4, resampler_dim_head=32, decoder_depth=1, decoder_heads=4,
    vision_dtype="float32",
)

PRETRAIN_FLAGS = dict(atten_goal=4, atten_goal_state=True, atten_only_obs=True)


def _ft(lr=1e-3, batch=512, warmup=1000, total=20_000, **kw) -> TrainConfig:
    return TrainConfig(phase="finetune", lr=lr, batch_size=batch, warmup_steps=warmup, total_steps=total, **kw)


def _pt(lr=1e-4, batch=640, warmup=1500, total=30_000, **kw) -> TrainConfig:
    return TrainConfig(phase="pretrain", lr=lr, batch_size=batch, warmup_steps=warmup, total_steps=total, **kw)


def _presets() -> dict[str, Config]:
    calvin_data = DataConfig(datasets=("calvin",), window=13)
    libero_data = DataConfig(datasets=("libero_10",), window=10)
    calvin_eval = EvalConfig(suite="calvin")
    libero_eval = EvalConfig(suite="libero_10", max_steps=600, temporal_ensembling=True)
    p: dict[str, Config] = {}
    p["seer"] = Config("seer", SEER, calvin_data, _ft(), calvin_eval)
    p["seer_large"] = Config("seer_large", SEER_LARGE, calvin_data, _ft(), calvin_eval)
    # CALVIN ABC-D (reference section 0). Step counts: 20 epochs of the nominal batch count.
    p["calvin_pretrain"] = Config(
        "calvin_pretrain", replace(SEER, seq_len=14, **PRETRAIN_FLAGS),
        DataConfig(datasets=("calvin_play",), window=17, language="no lang"),
        _pt(batch=640, warmup=1523, total=20 * 1523), calvin_eval)
    p["calvin_finetune"] = Config(
        "calvin_finetune", SEER, calvin_data,
        _ft(batch=512, warmup=1000, total=20_000, reset_action_token=True, reset_obs_token=True), calvin_eval)
    p["calvin_scratch"] = Config("calvin_scratch", SEER, calvin_data, _ft(batch=512), calvin_eval)
    p["calvin_large_pretrain"] = Config(
        "calvin_large_pretrain", replace(SEER_LARGE, seq_len=14, attn_robot_proprio_state=True, **PRETRAIN_FLAGS),
        DataConfig(datasets=("calvin_play",), window=17, language="no lang"), _pt(batch=512), calvin_eval)
    p["calvin_large_finetune"] = Config("calvin_large_finetune", SEER_LARGE, calvin_data, _ft(batch=512),
                                        calvin_eval)
    # LIBERO-LONG: pretrain on LIBERO-90, fine-tune on LIBERO-10.
    libero_model = replace(SEER, seq_len=7, gripper_width=True)
    p["libero_pretrain"] = Config(
        "libero_pretrain", replace(libero_model, seq_len=11, mask_l_obs_ratio=0.5, **PRETRAIN_FLAGS),
        DataConfig(datasets=("libero_90",), window=11), _pt(batch=640, grad_accum=8),
        EvalConfig(suite="libero_90", max_steps=600))
    p["libero_finetune"] = Config(
        "libero_finetune", libero_model, libero_data,
        _ft(batch=512, grad_accum=4, reset_action_token=True, reset_obs_token=True), libero_eval)
    p["libero_scratch"] = Config("libero_scratch", libero_model, libero_data, _ft(batch=512, grad_accum=4),
                                 libero_eval)
    # Real-robot pretraining on DROID and on an OXE mixture, and real fine-tuning.
    real_pt_model = replace(SEER, seq_len=11, **PRETRAIN_FLAGS)
    p["droid_pretrain"] = Config(
        "droid_pretrain", real_pt_model, DataConfig(datasets=("droid",), window=11),
        _pt(batch=2048, grad_accum=2, warmup=3 * 11_300, total=20 * 11_300), EvalConfig(suite="real"))
    p["oxe_pretrain"] = Config(
        "oxe_pretrain", real_pt_model, DataConfig(mixture="droid_oxe_magic", window=11),
        _pt(batch=2048, grad_accum=2), EvalConfig(suite="real"))
    p["real_finetune"] = Config(
        "real_finetune", replace(SEER, seq_len=7), DataConfig(window=10),
        _ft(batch=512, grad_accum=4, reset_action_token=True, reset_obs_token=True),
        EvalConfig(suite="real", temporal_ensembling=True))
    # CPU shapes for tests and the demo.
    # `tiny` is the shape of the unit tests: its frozen encoders may stay at random init.
    p["tiny"] = Config("tiny", TINY, DataConfig(window=TINY.seq_len + 3, rgb_pad=2, gripper_pad=1),
                       _ft(lr=1e-3, batch=8, warmup=10, total=200, grad_clip=1.0, allow_random_frozen=True))
    p["tiny_pretrain"] = Config(
        "tiny_pretrain", replace(TINY, seq_len=6, atten_goal=2, atten_goal_state=True, atten_only_obs=True),
        DataConfig(window=7, goal_offset=2, rgb_pad=2, gripper_pad=1),
        _pt(lr=1e-3, batch=8, warmup=10, total=200, grad_clip=1.0, allow_random_frozen=True))
    # `small` trains on the playtable without pretrained weights: both encoders train end to end, and the
    # instruction is a learned bag of token embeddings (a randomly initialised text tower does not separate
    # the tasks' instructions, and one trained from scratch collapses; docs/playtable.md).
    p["small"] = Config("small", SMALL, DataConfig(window=SMALL.seq_len + 3, rgb_pad=4, gripper_pad=2),
                        _ft(lr=1e-3, batch=32, warmup=50, total=1500, grad_clip=1.0, train_encoders=ENCODERS))
    # `small` pretraining on language-free play (the reference's recipe: goal image and state, [INV] sees
    # observations only); K = 6 + atten_goal, so a `small` fine-tune slices its timestep embedding 8 -> 6.
    p["small_pretrain"] = Config(
        "small_pretrain", replace(SMALL, seq_len=SMALL.seq_len + 2, **{**PRETRAIN_FLAGS, "atten_goal": 2}),
        DataConfig(window=SMALL.seq_len + 5, goal_offset=2, rgb_pad=4, gripper_pad=2, language="no lang"),
        _pt(lr=1e-3, batch=32, warmup=50, total=1500, grad_clip=1.0, train_encoders=ENCODERS))
    return p


PRESETS: dict[str, Config] = _presets()


def get_preset(name: str) -> Config:
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown preset {name!r}; known presets: {', '.join(sorted(PRESETS))}") from None


def is_override(token: str) -> bool:
    """Whether a command-line token is an override `section.field=value` of a config section (model, data,
    train, eval); `override` then checks the field."""
    path, eq, _ = token.partition("=")
    section, dot, key = path.partition(".")
    sections = {f.name for f in dataclasses.fields(Config) if f.name != "name"}
    return bool(eq and dot and key) and section in sections


def override(cfg: Config, assignments: list[str]) -> Config:
    """Apply `section.field=value` assignments (e.g. `train.lr=3e-4`), each value parsed by its field's
    annotation (`parse_value`)."""
    for a in assignments:
        if "=" not in a or "." not in a.split("=", 1)[0]:
            raise ValueError(f"override {a!r} must look like section.field=value")
        path, value = a.split("=", 1)
        section, key = path.split(".", 1)
        part = getattr(cfg, section, None)
        if not dataclasses.is_dataclass(part):
            raise ValueError(f"override {a!r}: unknown section {section!r} (model, data, train, eval)")
        types_ = field_types(type(part))
        if key not in types_:
            raise ValueError(f"override {a!r}: {section} has no field {key!r}; fields: {', '.join(sorted(types_))}")
        new_part = replace(part, **{key: parse_value(value, types_[key], path)})
        cfg = replace(cfg, **{section: new_part})
    return cfg


def to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


# Values earlier versions saved that are spelled otherwise now: eval.suite "libero" was LIBERO-LONG.
RENAMED_VALUES: dict[tuple[str, str], dict[Any, Any]] = {("eval", "suite"): {"libero": "libero_10"}}


def from_dict(d: dict) -> Config:
    """The Config of a `to_dict` dict (a saved config.json): missing fields take their defaults, unknown keys
    are an error, lists become tuples and `RENAMED_VALUES` are read in today's spelling."""

    def build(section, cls, values):
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
        kw = {}
        for k, v in values.items():
            v = tuple(v) if isinstance(v, list) else v
            kw[k] = RENAMED_VALUES.get((section, k), {}).get(v, v)
        return cls(**kw)

    parts = {name: build(name, cls, d.get(name, {})) for cls, name in _section_names().items()}
    return Config(name=d.get("name", "custom"), **parts)


def to_json(cfg: Config) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_json(text: str) -> Config:
    return from_dict(json.loads(text))
