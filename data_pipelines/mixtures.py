"""Named dataset mixtures with OXE-style weights.

A weight multiplies a dataset's size: dataset i is sampled with probability proportional to
w_i * N_i, N_i its number of transitions (= windows with padding masks), the way the reference's
`s_ratio` repeats episodes and Octo's size-balanced weights work. Equal weights are uniform over
windows. Entries are builder names looked up under the data directory ("name@spec" picks a
dataset spec: a shipped name or a .toml file).

`droid_oxe_magic` (the `oxe_pretrain` preset): DROID with the three OXE sets we standardize (bridge and
fractal have no wrist camera: their wrist view is black). TACO-Play gets 2.0, its `s_ratio` in the reference's OXE mixture; fractal, the largest OXE set, is
halved so that it does not crowd out the others; DROID and bridge get 1.0. Prefer
`normalization=q01_q99` for mixtures: "fixed" scaling is only meaningful for DROID and TACO.
"""

from __future__ import annotations

MIXTURES: dict[str, tuple[tuple[str, float], ...]] = {
    "droid_oxe_magic": (("droid", 1.0), ("bridge_dataset", 1.0), ("fractal20220817_data", 0.5),
                        ("taco_play", 2.0)),
    "oxe_magic": (("bridge_dataset", 1.0), ("fractal20220817_data", 0.5), ("taco_play", 2.0)),
}


def get_mixture(name: str) -> tuple[tuple[str, float], ...]:
    try:
        return MIXTURES[name]
    except KeyError:
        raise KeyError(f"unknown mixture {name!r}; known: {', '.join(sorted(MIXTURES))}") from None


def mixture_probabilities(weights: list[float], sizes: list[int]) -> list[float]:
    """p_i = w_i N_i / sum_j w_j N_j."""
    if len(weights) != len(sizes):
        raise ValueError(f"{len(weights)} weights for {len(sizes)} datasets")
    if any(w < 0 for w in weights) or not any(w > 0 for w in weights):
        raise ValueError(f"mixture weights {weights} must be >= 0 with at least one > 0")
    mass = [w * n for w, n in zip(weights, sizes)]
    total = sum(mass)
    if total <= 0:
        raise ValueError(f"mixture has no data: weights {weights}, sizes {sizes}")
    return [m / total for m in mass]
