"""Is a variant hard for a policy because of where its furniture stands or because of its colours?

    python experiments/playtable_colour_swap.py --layout D --colours A --checkpoint CKPT --json OUT.json \
        [eval sim arguments ...]

registers two scenes for this process only, D's furniture in A's colours (`DcolA`) and A's furniture in D's
colours (`AcolD`), and runs `seer-jax eval sim` on both with the arguments given (default: the 8 articulated
tasks, 32 chains, 180 steps a subtask). Compare with the same checkpoint's evaluation on D and A themselves.
The rendering runs in this process (the Warp renderer), so the scenes need no registration elsewhere.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from seer_jax import cli  # noqa: E402
from seer_jax.envs import scene  # noqa: E402

TASKS = ("open_drawer,close_drawer,move_slider_left,move_slider_right,turn_on_lightbulb,turn_off_lightbulb,"
         "turn_on_led,turn_off_led")


def swapped(layout: str, colours: str) -> str:
    """Register `layout`'s furniture in `colours`' colours as `<layout>col<colours>`; returns its name."""
    name = f"{layout}col{colours}"
    paint = scene.get_variant(colours)
    scene.VARIANTS[name] = dataclasses.replace(scene.get_variant(layout), name=name,
                                               **{c: getattr(paint, c) for c in scene.COLOUR_FIELDS})
    return name


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layout", default="D")
    p.add_argument("--colours", default="A")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--json", required=True)
    args, rest = p.parse_known_args()
    try:
        names = [swapped(args.layout, args.colours), swapped(args.colours, args.layout)]
    except ValueError as e:
        raise SystemExit(f"playtable_colour_swap: {e}") from None
    defaults = {"--chains": "32", "--num-envs": "32", "--max-steps": "180", "--tasks": TASKS}
    extra = [x for k, v in defaults.items() if k not in rest for x in (k, v)]
    return cli.main(["eval", "sim", "--checkpoint", args.checkpoint, "--variants", ",".join(names),
                     "--json", args.json, *extra, *rest])


if __name__ == "__main__":
    raise SystemExit(main())
