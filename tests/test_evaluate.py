"""training.evaluate's issue-14 criteria and --variant options (no simulation)."""
import json
import math

import numpy as np
import pytest

from foam_warp.scene.errors import UserError
from training import eval_report, evaluate


def _summary(method, mse_d, mse_z, foam_mean, flicker_var, scene="pool"):
    return {"scene": scene, "method": method, "frames": 3, "mse_d": mse_d, "mse_z": mse_z, "psnr_d": 30.0,
            "psnr_z": 30.0, "foam_max": int(foam_mean) + 5, "foam_mean": foam_mean, "flicker_var": flicker_var,
            "ms_per_map": 0.1}


BASE = [_summary("none", 1.0, 1.0, 150.0, 9.0), _summary("binomial", 0.5, 0.4, 120.0, 4.0),
        _summary("adaptive", 0.0, 0.0, 100.0, 2.0)]


def _checks(row):
    return {(c["name"], c["reference"]): c for c in row["checks"]}


def test_criteria_pass_and_fail():
    good = _summary("network", 0.1, 0.1, 102.0, 1.5)
    bad = _summary("network_t", 0.6, 0.1, 111.0, 2.5)   # MSE D above binomial, foam 111%, flicker above adaptive
    crit = eval_report.criteria(BASE + [good, bad])
    assert [(c["scene"], c["method"]) for c in crit] == [("pool", "network"), ("pool", "network_t")]
    g, b = crit
    assert g["all_pass"] and all(c["pass"] for c in g["checks"])
    assert set(_checks(g)) == {("flicker_var", "adaptive"), ("foam_share", "adaptive"), ("mse_d", "binomial"),
                               ("mse_z", "binomial")}  # no dncnn run: no dncnn checks
    cb = _checks(b)
    assert not b["all_pass"]
    assert not cb[("mse_d", "binomial")]["pass"] and cb[("mse_z", "binomial")]["pass"]
    assert not cb[("foam_share", "adaptive")]["pass"] and cb[("foam_share", "adaptive")]["value"] == pytest.approx(1.11)
    assert not cb[("flicker_var", "adaptive")]["pass"] and cb[("flicker_var", "adaptive")]["bound"] == 2.0
    assert eval_report.criteria_verdicts(crit) == {"network": True, "network_t": False}


def test_criteria_foam_bounds_and_dncnn():
    dn = _summary("dncnn", 0.05, 0.2, 100.0, 1.0)
    rows = {m: eval_report.criteria(BASE + [dn, _summary("network", 0.04, 0.3, foam, 1.0)])[0]
            for m, foam in (("lo", 95.0), ("hi", 110.0), ("below", 94.9))}
    for key in ("lo", "hi", "below"):
        c = _checks(rows[key])
        assert c[("mse_d", "dncnn")]["pass"] and not c[("mse_z", "dncnn")]["pass"]  # 0.3 > dncnn's 0.2
        assert c[("mse_z", "binomial")]["pass"]
    assert _checks(rows["lo"])[("foam_share", "adaptive")]["pass"]
    assert _checks(rows["hi"])[("foam_share", "adaptive")]["pass"]
    assert not _checks(rows["below"])[("foam_share", "adaptive")]["pass"]
    assert not any(r["all_pass"] for r in rows.values())  # dncnn's MSE Z is lower
    dncnn_rows = [r for r in eval_report.criteria(BASE + [dn]) if r["method"] == "dncnn"]
    assert dncnn_rows == []  # dncnn is a baseline, not judged


def test_criteria_missing_references_and_nan_fail():
    crit = eval_report.criteria([_summary("network", 0.1, 0.1, 100.0, math.nan)])
    assert not crit[0]["all_pass"] and not any(c["pass"] for c in crit[0]["checks"])
    zero = eval_report.criteria([_summary("adaptive", 0, 0, 0.0, 2.0), _summary("network", 0, 0, 0.0, 1.0)])[0]
    assert not _checks(zero)[("foam_share", "adaptive")]["pass"]
    table = "\n".join(eval_report.criteria_table(crit + [zero]))
    assert "no adaptive run: FAIL" in table and "no binomial run: FAIL" in table
    assert "adaptive has no foam: FAIL" in table


def test_criteria_in_report_and_json(tmp_path):
    results = []
    for method, scale, foam, flick in (("none", 1.0, 150, 9.0), ("binomial", 0.5, 120, 4.0),
                                       ("adaptive", 0.0, 100, 2.0), ("network", 0.2, 101, 1.0),
                                       ("network_t", 0.7, 100, 1.0)):
        for scene in ("a", "b"):
            r = evaluate.MethodResult(scene, method, 1 / 30)
            M = np.ones((4, 5))
            for f in range(2):
                t = np.full((4, 5), 1.0 + f)
                r.add_frame(t + scale, t + scale, t, t, M)
                r.foam.append(foam)
            r.flicker_series, r.flicker_var, r.ms_per_map = [flick], flick, 0.1
            results.append(r)
    path = evaluate.write_report(results, tmp_path / "rep", {"device": "cpu"})
    text = path.read_text()
    assert "- network: all criteria hold on every scene: yes" in text
    assert "- network_t: all criteria hold on every scene: no" in text
    assert "| network | 1 < 2: pass | 101.0% in 95-110%: pass | 0.04 < 0.25: pass |" in text
    assert "0.49 < 0.25: FAIL" in text and text.count("Criteria on ") == 2
    data = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert data["criteria_all_scenes"] == {"network": True, "network_t": False}
    assert len(data["criteria"]) == 4 and data["criteria"][0]["checks"][1]["bound"] == [0.95, 1.1]


def test_variant_parsing(tmp_path):
    ckpt = tmp_path / "a.pt"
    ckpt.write_bytes(b"x")
    assert evaluate.parse_variants([f"temporal={ckpt}", f"T_2={ckpt}"]) == {
        "network_temporal": str(ckpt), "network_T_2": str(ckpt)}
    assert evaluate.parse_variants([]) == {}
    for item, msg in ((f"bad-name={ckpt}", "only letters, digits and _"), (f"a b={ckpt}", "only letters"),
                      ("nameonly", "expected NAME=CKPT"), (f"={ckpt}", "expected NAME=CKPT"),
                      ("x=", "expected NAME=CKPT"), (f"x={tmp_path / 'missing.pt'}", "no checkpoint file"),
                      (f"x={tmp_path}", "no checkpoint file")):
        with pytest.raises(UserError, match=msg):
            evaluate.parse_variants([item])
    with pytest.raises(UserError, match="named twice"):
        evaluate.parse_variants([f"x={ckpt}", f"x={ckpt}"])
    assert evaluate.is_network_method("network_x") and evaluate.is_network_method("dncnn")
    assert not evaluate.is_network_method("adaptive")
    assert evaluate.method_overrides("network_x", {"network_x": "c.pt"}) == [
        "denoiser.kind=network", "denoiser.checkpoint=c.pt"]


@pytest.mark.parametrize("variant,msg", [("bad.name=x.pt", "NAME must hold only"),
                                         ("ok=/nonexistent/ckpt.pt", "no checkpoint file"),
                                         ("junk={junk}", "network_junk: ")])
def test_variant_errors_exit_2_without_traceback(tmp_path, capsys, variant, msg):
    junk = tmp_path / "junk.pt"
    junk.write_text("not a checkpoint")
    rc = evaluate.main(["--scenes", "x.yaml", "--out", str(tmp_path / "rep"), "--methods", "none",
                        "--variant", variant.format(junk=junk)])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and "Traceback" not in err and err.startswith("error: ")
    assert not (tmp_path / "rep").exists()


def test_run_method_leaves_the_methods_maps_in_place(monkeypatch):
    """The adaptive target is computed beside the run's maps; the next frame must find the
    method's own D*, Z* in the maps' filtered arrays."""
    import warp as wp
    from types import SimpleNamespace

    seen = []

    class Screen:
        def __init__(self):
            z = lambda: wp.zeros((3, 4), dtype=wp.float32, device="cpu")  # noqa: E731
            self.maps = SimpleNamespace(mask=z(), accel=z(), depth=z(), accel_f=z(), depth_f=z())
            self.maps.mask.fill_(1.0)

        def filter(self, kind, out=None):
            accel_f, depth_f = out if out is not None else (self.maps.accel_f, self.maps.depth_f)
            accel_f.fill_(-1.0 if kind == "adaptive" else 0.0)
            depth_f.fill_(-1.0 if kind == "adaptive" else 0.0)

    class Sim:
        def __init__(self, scene, scene_path=None, device="cpu", write_outputs=True):
            self.scene, self.device, self.screen, self.foam = scene, wp.get_device("cpu"), Screen(), None

        def frames(self):
            for f in range(self.scene.time.frames):
                seen.append((float(self.screen.maps.accel_f.numpy()[0, 0]), float(self.screen.maps.depth_f.numpy()[0, 0])))
                self.screen.maps.accel_f.fill_(float(f + 1))
                self.screen.maps.depth_f.fill_(float(f + 10))
                yield {"frame": f + 1, "foam": {"foam_count": 0}}

    def load_scene(path, overrides=()):
        frames = int([o for o in overrides if o.startswith("time.frames=")][-1].split("=")[1])
        return SimpleNamespace(name="s", time=SimpleNamespace(fps=30.0, frames=frames))

    monkeypatch.setattr(evaluate, "_load_backend", lambda: (load_scene, Sim))
    r = evaluate.run_method("s.yaml", "none", {}, "cpu", [], 3, repeats=1, log=lambda s: None)
    assert seen == [(0.0, 0.0), (1.0, 10.0), (2.0, 11.0)]
    assert r.mse_d == [4.0, 9.0, 16.0]
