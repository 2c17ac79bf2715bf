"""Action normalisation stats as they travel with a checkpoint or an export."""

from __future__ import annotations

from typing import Literal, get_args

# fixed: arm * the dataset's fixed scale (the reference); mean_std, q01_q99: from the dataset's action
# stats; none: as standardized.
Normalization = Literal["fixed", "mean_std", "q01_q99", "none"]
MODES: tuple[str, ...] = get_args(Normalization)
