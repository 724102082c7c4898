"""The case generators of ``benchmarks.fuzz``: hostile scenes, damaged caches, records, restart
checkpoints and denoiser checkpoints, each with the outcome the README promises for it.

A generator takes a seeded ``random.Random`` and ``k`` (counting its family's cases in the run)
and returns a :class:`Case`: the files to write into the case's folder (``setup``), the
command-line arguments, the folder the run writes (``out``) and what is expected (``expect``, a
key of :data:`.common.EXPECT`). Families with a list of named variants draw them in a seeded
order, so a small run covers different variants per seed; the mutation families draw their
edits freshly per case. Everything runs on the tiny scene of
``tests/tiny_scenes.py`` (8 cells, a few frames), so a case that runs takes seconds.

One module per concern: ``common`` (the case, the promised outcomes, the earlier run, variant
order, file damage), ``scene_docs`` (building and editing scenes), the scene-file families in
``malformed_scenes``, ``edge_scenes`` and ``cli``, and the damaged-file families in
``damaged_cache``, ``damaged_records``, ``damaged_checkpoint`` and ``denoiser_checkpoint``.
This module deals the cases out (:data:`FAMILIES`, :func:`generate`).
"""
from __future__ import annotations

import random

from . import common
from .cli import gen_cli
from .common import Case
from .damaged_cache import gen_damaged_cache
from .damaged_checkpoint import gen_damaged_checkpoint
from .damaged_records import gen_damaged_records
from .denoiser_checkpoint import gen_denoiser_checkpoint
from .edge_scenes import gen_degenerate, gen_odd, gen_warnings
from .malformed_scenes import gen_extreme_number, gen_multi_problem, gen_mutation, gen_structure

FAMILIES = {
    "degenerate": gen_degenerate,
    "damaged_checkpoint": gen_damaged_checkpoint,
    "denoiser_checkpoint": gen_denoiser_checkpoint,
    "damaged_cache": gen_damaged_cache,
    "damaged_records": gen_damaged_records,
    "multi_problem": gen_multi_problem,
    "warnings": gen_warnings,
    "mutation": gen_mutation,
    "extreme_number": gen_extreme_number,
    "structure": gen_structure,
    "odd": gen_odd,
    "cli": gen_cli,
}
"""Family name -> generator, in the order cases are dealt (case i belongs to family i mod 12):
a run of 16 draws two of each of the first four."""


def generate(count: int, seed: int) -> list[Case]:
    """``count`` cases dealt round-robin over the families; variant k of a family, in an order
    shuffled by ``seed``; random edits drawn from a generator seeded by (seed, case index)."""
    common.ORDER_SEED = seed
    names = list(FAMILIES)
    cases = []
    for i in range(count):
        family = names[i % len(names)]
        cases.append(FAMILIES[family](random.Random(f"fuzz:{seed}:{i}"), i // len(names)))
    return cases
