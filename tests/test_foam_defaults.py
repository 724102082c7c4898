"""The foam defaults on real scenes at tiny size (issue 11 point 2; benchmarks/foam_defaults.py
measures the full table): no foam from still or gently sloshing water, and emitted totals that do
not change with the frame rate or the grid resolution."""
from benchmarks.foam_defaults import DAM, SLOSH, TANK, run_case


def test_defaults_rest_emits_nothing_and_fps_does_not_change_the_total(device):
    """Still water emits no foam; a dam break emits foam, the same total at 24 and 48 fps."""
    rest = run_case(TANK, ["domain.resolution=12", "screen.resolution=[60, 45]"], device, seconds=0.2)
    assert rest["emitted"] == 0 and rest["water"] > 0
    tiny = ["domain.resolution=16", "screen.resolution=[100, 75]", "time.dt=0.0208333333"]
    a, b = (run_case(DAM, tiny + [f"time.fps={fps}"], device, seconds=0.5) for fps in (24, 48))
    assert a["emitted"] > 0.005 * a["water"]
    assert abs(a["emitted"] - b["emitted"]) <= 0.25 * min(a["emitted"], b["emitted"])


def test_defaults_slosh_emits_nothing_and_grid_resolution_does_not_change_the_total(device):
    """A 2 cm step sloshing in the tank (speeds under 0.35 m/s) emits no foam; the dam break at
    24 and 32 cells emits totals within 30% (the issue's bound for 32/48/64). At 16 cells (6 cm) the
    10 cm crest scale spans under two cells and the foam falls by a third (3,777 against 5,595)."""
    slosh = run_case(TANK, SLOSH + ["domain.resolution=12", "screen.resolution=[60, 45]"], device, seconds=0.3)
    assert 0.05 < slosh["max_speed"] < 0.35 and slosh["emitted"] == 0
    coarse, fine = (run_case(DAM, [f"domain.resolution={r}", "screen.resolution=[100, 75]"], device, seconds=0.5)
                    for r in (24, 32))
    assert fine["water"] > 2 * coarse["water"] and coarse["emitted"] > 0
    assert abs(coarse["emitted"] - fine["emitted"]) <= 0.3 * min(coarse["emitted"], fine["emitted"])
