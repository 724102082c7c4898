"""The machinery every fuzz family shares: the :class:`Case` a generator returns, the outcomes a
case may promise (:data:`EXPECT`, :data:`EXITS`), the earlier run the damaged-file families copy,
the seeded order of a family's variants, and the few ways of damaging a file.

Kept apart from the families so that each family module holds only its own variants.
"""
from __future__ import annotations

import importlib.util
import json
import random
import shutil
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("_fuzz_tiny_scenes", ROOT / "tests" / "tiny_scenes.py")
_tiny = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tiny)

USER_FILE = "notes.txt"
"""A file of the user's own, put into every earlier run's folder: no run may touch it."""

BASE_FRAMES = 3
BASE_TEXT = (_tiny.still_tank("tiny", BASE_FRAMES)
             .replace("foam: {enabled: false}\n", "foam: {enabled: true, max_particles: 2000}\n")
             + "screen: {resolution: [40, 30]}\n"
             + "output: {usd: true, checkpoint_every: 2}\n")
"""The scene of the earlier run the damaged-file cases copy: TINY with foam on (``--water-from``
needs it), 40x30 maps and a checkpoint at frame 2, so that ``--resume`` simulates frame 3."""
BASE_SCENE = "base.yaml"
BASE_RUN = "run"
CHECKPOINT = f"checkpoints/{2:04d}.npz"

EXPECT = {
    "refuse": "exit 2: one line 'error: ...', nothing simulated, nothing touched",
    "run": "exit 0: stderr holds only 'warning: ' / 'note: ' lines",
    "warn": "exit 0 and at least one 'warning: ' line",
    "refuse_or_warn": "refuse, or run with at least one 'warning: ' line",
    "clean": "refuse or run",
    "clean3": "refuse, run or a one-line blow-up (exit 3)",
    "midrun": "refuse, or exit 1 with one line 'error: ...' (a damaged cache frame found mid-run)",
    "midrun_or_run": "midrun, or run",
    "midrun_or_warn": "midrun, or run with at least one 'warning: ' line",
}
"""What a case may end with (checked by ``benchmarks.fuzz.judge``)."""

ORDER_SEED = 0
"""The seed of the run (set by ``generate``): it orders each family's variants (:func:`pick`)."""

EXITS = {"refuse": {2}, "run": {0}, "warn": {0}, "refuse_or_warn": {0, 2}, "clean": {0, 2}, "clean3": {0, 2, 3},
         "midrun": {1, 2}, "midrun_or_run": {0, 1, 2}, "midrun_or_warn": {0, 1, 2}}


@dataclass
class Case:
    family: str
    variant: str
    expect: str
    args: list                      # after "python -m foam_warp.run"; --device cpu is added
    out: str = "out"                # the folder the run writes, relative to the case's folder
    setup: Callable | None = None   # setup(folder, ctx, rng): writes the case's inputs
    files: dict = field(default_factory=dict)   # name -> str | bytes, written before setup
    needs_base: bool = False        # copies the earlier run (ctx.base_run) in


class Context:
    """What setups share: the earlier run's folder (made once) and a lock for pxr and torch."""

    def __init__(self, base_run: Path | None = None):
        self.base_run = base_run
        self.lock = threading.Lock()


def write_files(folder: Path, files: dict) -> None:
    for name, data in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            path.write_bytes(data.encode("utf-8", "surrogatepass"))
        else:
            path.write_bytes(data)


def copy_run(ctx: Context, folder: Path, name: str = BASE_RUN) -> Path:
    """The earlier run, copied into ``folder/name``, with the user's own file in it."""
    target = folder / name
    shutil.copytree(ctx.base_run, target, symlinks=True)
    (target / USER_FILE).write_text("mine: no run may remove or change this\n")
    return target


# ---------------------------------------------------------------------------------------------
# The order of a family's variants

LEADS = {
    "degenerate": ["keyframes_1e-300_apart", "coincident_mesh", "camera_near_1e-30", "spacing_tiny_preview",
                   "pressure_tolerance_1e-30", "foam_rate_1e300", "zero_box", "screen_1x1", "zero_cylinder_zero_axis"],
    "checkpoint": ["count_max_int", "frame_negative", "positions_float64", "positions_2d", "nan_positions",
                   "truncated_zip"],
    "denoiser": ["nan_weights", "kernel_100001", "truncated", "text_file"],
    "cache": ["truncated", "random_bytes", "root_garbage"],
    "records": ["jsonl_random_bytes", "scene_string"],
    "warnings": ["camera_looks_away", "camera_inside_solid", "foam_rate_zero"],
}
"""The variants the issue names, drawn first (in this order) whatever the seed; the rest follow
in the seeded order."""


def _variant_name(variant) -> str:
    return variant if isinstance(variant, str) else variant[0]


def pick(rng: random.Random, variants: list, k: int, salt: str):
    """Variant k of a list: the family's :data:`LEADS`, then the others in an order shuffled by
    the run's seed."""
    lead = [next(v for v in variants if _variant_name(v) == name) for name in LEADS.get(salt, [])]
    rest = [v for v in variants if _variant_name(v) not in LEADS.get(salt, [])]
    random.Random(f"{salt}:{ORDER_SEED}").shuffle(rest)
    order = lead + rest
    return order[k % len(order)]


# ---------------------------------------------------------------------------------------------
# Damaging a file

def truncate(path: Path, rng, keep=None) -> None:
    data = path.read_bytes()
    n = int(len(data) * (keep if keep is not None else rng.uniform(0.1, 0.9)))
    path.write_bytes(data[:n])


def randomise(path: Path, rng) -> None:
    size = max(path.stat().st_size, 64)
    path.write_bytes(rng.randbytes(size))


def flip_bytes(path: Path, rng, count=32) -> None:
    data = bytearray(path.read_bytes())
    for _ in range(count):
        i = rng.randrange(len(data))
        data[i] = rng.getrandbits(8)
    path.write_bytes(bytes(data))


def edit_json(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))

