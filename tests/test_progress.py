"""The progress bar's ms/step is the water step alone (``flip_ms_per_step`` of the frame record)."""
from foam_warp import run
from foam_warp.scene.loader import validate_scene

TINY = {"name": "tiny", "time": {"dt": 0.01, "fps": 25, "frames": 2},
        "domain": {"upper": [0.5, 0.5, 0.5], "resolution": 8},
        "fluid": {"particles_per_cell": 2, "blocks": [{"lower": [0, 0, 0], "upper": [0.5, 0.2, 0.5]}]},
        "foam": {"enabled": False}, "denoiser": {"kind": "adaptive"}}


def test_frame_record_has_the_water_step_time():
    from foam_warp.simulation import Simulation

    sim = Simulation(validate_scene(TINY), device="cpu", write_outputs=False)
    record = sim.advance_frame()
    assert sim.steps_per_frame == 4
    flip_total = sim.clock.total_ms["flip_step"]
    assert record["flip_ms_per_step"] == flip_total / 4
    assert 0 < record["flip_ms_per_step"] < record["ms_per_step"]  # the frame also splats and filters maps


def test_bar_shows_the_water_step(tmp_path, monkeypatch, capsys):
    import yaml

    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(TINY))
    monkeypatch.chdir(tmp_path)
    import tqdm

    from foam_warp.simulation import Simulation

    original = Simulation.advance_frame

    def advance_frame(self):
        record = original(self)
        record.update(flip_ms_per_step=123.4, ms_per_step=999.0)
        return record

    monkeypatch.setattr(Simulation, "advance_frame", advance_frame)
    seen = []

    class Bar(tqdm.tqdm):
        def set_postfix_str(self, s="", refresh=True):
            seen.append(s)
            super().set_postfix_str(s, refresh)

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    assert run.main(["tiny.yaml", "--device", "cpu", "--out", "o"]) == 0
    assert len(seen) == 2 and all("123.4 ms/step" in s for s in seen)
    assert (tmp_path / "o" / "tiny.usda").is_file()
