"""Writing a conversion: the project's checkpoint (Orbax params + config JSON), the tokenizer, the report.

Layout of OUT: `OUT/<step>/{params,config}` (`seer_jax.checkpoint.save_checkpoint`), plus
`OUT/tokenizer/bpe_simple_vocab_16e6.txt.gz` when the conversion includes the CLIP text tower (the
`load_tokenizer(OUT)` of `seer_jax.model.tokenizer` finds it there) and `OUT/conversion_report.json`.
"""

from __future__ import annotations

import json
from pathlib import Path

from seer_jax.config import Config
from seer_jax.convert.weights import Report
from seer_jax.model.tokenizer import write_vocab

REPORT_FILENAME = "conversion_report.json"
TOKENIZER_DIR = "tokenizer"


def save_converted(out: str | Path, params: dict, config: Config, report: Report, merges=None, step: int = 0) -> Path:
    """Save a converted parameter tree as seer-jax checkpoint step `step` of `out`; returns the step directory."""
    from seer_jax.checkpoint import save_checkpoint

    out = Path(out).expanduser().absolute()
    step_dir = save_checkpoint(out, step, params, config)
    if merges is not None:
        write_vocab(out / TOKENIZER_DIR, merges)
    (out / REPORT_FILENAME).write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    return step_dir
