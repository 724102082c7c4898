"""The smallest scene files the CLI, loop and writer tests run as real processes."""


def still_tank(name: str, frames: int) -> str:
    """A scene file: water 0.2 m deep at rest in a 0.5 m cube of 8 cells, no foam, no denoiser."""
    return (f"name: {name}\n"
            f"time: {{dt: 0.02, fps: 25, frames: {frames}}}\n"
            "domain: {upper: [0.5, 0.5, 0.5], resolution: 8}\n"
            "fluid: {particles_per_cell: 2, blocks: [{lower: [0, 0, 0], upper: [0.5, 0.2, 0.5]}]}\n"
            "foam: {enabled: false}\n"
            "denoiser: {kind: none}\n")


TINY = still_tank("tiny", 2)
TANK = still_tank("tank", 6)
