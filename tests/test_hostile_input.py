"""Hostile input (issue 12, point 7): one error line naming the file, the key and the reason,
exit code 2, no traceback, quickly and before anything is simulated or written.

Every case goes through ``foam_warp.run.main``; the ones that used to crash the interpreter
or take minutes (deep nesting, an alias bomb, a 50 MB file, an unwritable output folder) also
run as real processes."""
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from foam_warp import run
from foam_warp.scene.loader import load_scene
from foam_warp.scene.yaml_reader import MAX_DEPTH, MAX_SCENE_BYTES
from child_env import child_env
from tiny_scenes import TINY

ALIAS_BOMB = "mystery:\n  a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"  {chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(9))


def _objs(folder: Path) -> None:
    (folder / "nofaces.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n")
    (folder / "missing.obj").write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 9\n")
    (folder / "nan.obj").write_text("v 0 0 nan\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")
    (folder / "latin1.obj").write_bytes(b"# caf\xe9\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n")


def _mesh(name):
    return [f"solids=[{{shape: mesh, path: {name}, center: [0.2, 0.3, 0.2]}}]"]


# (id, extra scene text, --set overrides or other arguments, key, words in the reason)
CASES = [
    ("control_char_in_file", "seed: 0\x01\n", [], None, "control character U+0001"),
    ("control_char_escaped", "", ["--set", 'output.dir="a\\0b"'], "output.dir", "control characters"),
    ("deep_nesting", "deep: " + "[" * 20_000 + "]" * 20_000 + "\n", [], "deep[0][0][0]...", f"deeper than {MAX_DEPTH}"),
    ("alias_bomb", ALIAS_BOMB, [], "mystery", "values with its aliases expanded"),
    ("recursive_alias", "loop: &l [*l]\n", [], "loop[0]", "recursive"),
    ("huge_rate", "", ["--set", "emitters=[{shape: sphere, center: [0.25, 0.4, 0.25], radius: 0.05, rate: 1.7e308}]"],
     "emitters[0].rate", "must be <= 1e+06"),
    ("huge_domain", "", ["--set", "domain.lower=[-1e308, 0, 0]", "--set", "domain.upper=[1e308, 1, 1]"],
     "domain.lower[0]", "must be >= -1e+06"),
    ("obj_without_faces", "", ["--set", *_mesh("nofaces.obj")], "solids[0].path", "no faces"),
    ("obj_missing_vertex", "", ["--set", *_mesh("missing.obj")], "solids[0].path", "missing.obj:4: face vertex index 9 is out of range"),
    ("obj_not_finite", "", ["--set", *_mesh("nan.obj")], "solids[0].path", "nan.obj:1: vertex coordinates must be finite"),
    ("obj_bad_encoding", "", ["--set", *_mesh("latin1.obj")], "solids[0].path", "latin1.obj:1: not UTF-8"),
    ("huge_screen", "", ["--set", "screen.resolution=[20000, 20000]"], "screen.resolution[0]", "must be <= 8192"),
    ("huge_filter", "", ["--set", "screen.filter.max_size=1000000001"], "screen.filter.max_size", "must be <= 63"),
    ("huge_seed", "", ["--set", "seed=100000000000000000000"], "seed", "must be <= 2147483647"),
    ("tiny_dt", "", ["--set", "time.dt=1e-300"], "time.dt", "steps per frame"),
    ("huge_frames", "", ["--frames", "1000000000000"], "time.frames", "must be <= 1000000"),
    ("huge_splat", "", ["--set", "screen.particle_radius=1"], "screen.particle_radius", "must be <= 8 cells"),
    ("long_name", "", ["--set", "name=" + "n" * 300], "name", "at most 100 characters"),
    ("overlong_folder_name", "", ["--out", "x" * 300], "output.dir", "bytes long; this file system allows"),
    ("overlong_path", "", ["--out", "/".join(["y" * 200] * 20)], "output.dir", "too long: the paths a run writes"),
    ("overlong_path_key", "", ["--out", "/".join(["y" * 200] * 21)], "output.dir", "at most 4096 characters"),
    ("output_under_a_file", "", ["--out", "tiny.yaml/out"], "output.dir", "is a file, not a folder"),
    ("missing_checkpoint", "", ["--set", "denoiser={kind: network, checkpoint: absent.pt}"], "denoiser.checkpoint",
     "absent.pt: no such file"),
    ("blocked_checkpoint", "", ["--set", "denoiser={kind: network, checkpoint: evil.pt}"], "denoiser.checkpoint",
     "blocked: the file asks to unpickle"),
]


def _setup(folder: Path, extra: str) -> None:
    (folder / "tiny.yaml").write_text(TINY + extra)
    _objs(folder)
    torch.save({"format": "foam_warp.denoise/1", "config": {}, "model": {}, "obj": os.system}, folder / "evil.pt")


def _check(code: int, err: str, key, words, folder: Path) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    first = err.splitlines()[0]
    prefix = "error: tiny.yaml: " + (f"{key}: " if key else "")
    assert first.startswith(prefix), err
    assert words in first, err
    assert not [p.name for p in folder.iterdir() if p.name not in ("tiny.yaml", "evil.pt") and not p.name.endswith(".obj")]


@pytest.mark.parametrize("extra, args, key, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_hostile_input_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, extra, args, key, words):
    _setup(tmp_path, extra)
    monkeypatch.chdir(tmp_path)
    code = run.main(["tiny.yaml", "--device", "cpu", *args])
    _check(code, capsys.readouterr().err, key, words, tmp_path)


def test_oversized_scene_file_is_refused_unread(tmp_path, monkeypatch, capsys):
    path = tmp_path / "tiny.yaml"
    with open(path, "wb") as f:
        f.write(TINY.encode())
        f.write(b"#" * (50 * 2**20) + b"\n")
    monkeypatch.chdir(tmp_path)
    assert run.main(["tiny.yaml", "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: tiny.yaml: is larger than 1 MiB; a scene file holds at most {MAX_SCENE_BYTES:,} bytes\n"


def test_memory_check_counts_the_maps(tmp_path, monkeypatch, capsys):
    """8192x8192 maps do not fit a machine with half the memory they need (whatever this one has)."""
    import foam_warp.device as device_module

    _setup(tmp_path, "")
    overrides = ["screen.resolution=[8192, 8192]", "denoiser.kind=network"]
    need = device_module.estimate_memory(load_scene(tmp_path / "tiny.yaml", overrides)).total
    monkeypatch.setattr(device_module, "available_memory", lambda device: need // 2)
    monkeypatch.chdir(tmp_path)
    code = run.main(["tiny.yaml", "--device", "cpu", *(a for o in overrides for a in ("--set", o))])
    err = capsys.readouterr().err
    assert code == 2 and "error: tiny.yaml: screen.resolution: the scene needs about" in err and "8192x8192 maps" in err


def _cli(folder, *args):
    return subprocess.run([sys.executable, "-m", "foam_warp.run", *args], cwd=folder, capture_output=True, text=True,
                          timeout=120, env=child_env())


@pytest.mark.parametrize("case", ["deep_nesting", "alias_bomb"])
def test_hostile_files_in_a_real_process(tmp_path, case):
    extra, args, key, words = next(c[1:] for c in CASES if c[0] == case)
    _setup(tmp_path, extra)
    result = _cli(tmp_path, "tiny.yaml", "--device", "cpu", *args)
    _check(result.returncode, result.stderr, key, words, tmp_path)
    assert len(result.stderr.splitlines()) == 1


def test_unwritable_output_in_a_real_process(tmp_path):
    """Refused before frame 1 (nothing simulated, no folder made), as any user, root included."""
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o555)
        target = locked / "out"
    elif os.path.isdir("/sys") and not os.access("/sys", os.W_OK | os.X_OK) or _mkdir_fails("/sys"):
        target = Path("/sys/foam_warp_test/out")  # sysfs refuses new folders even to root
    else:
        pytest.skip("no folder here is unwritable for this user")
    _setup(tmp_path, "")
    result = _cli(tmp_path, "tiny.yaml", "--device", "cpu", "--out", str(target))
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr and len(result.stderr.splitlines()) == 1
    assert result.stderr.startswith(f"error: tiny.yaml: output.dir: {target}: cannot write in "), result.stderr
    assert not target.exists()


def _mkdir_fails(folder: str) -> bool:
    import tempfile

    try:
        os.rmdir(tempfile.mkdtemp(dir=folder))
        return False
    except OSError:
        return True


COLD_CACHE_PROBE = """
import warp as wp
wp.config.log_level = wp.LOG_WARNING
from foam_warp.preflight import foam_warp_modules, has_cached_binary, kernel_cache_is_cold
print(kernel_cache_is_cold("cpu"))
import foam_warp.kernels.forces as forces
module = next(m for m in foam_warp_modules() if m.name == forces.__name__)
print(has_cached_binary(module, wp.get_device("cpu")))
wp.load_module(forces, device="cpu")
print(has_cached_binary(module, wp.get_device("cpu")))
"""


def test_cold_kernel_cache_is_detected(tmp_path):
    """An empty Warp kernel cache is cold; a module Warp compiled is found under the name checked."""
    result = subprocess.run([sys.executable, "-c", COLD_CACHE_PROBE], capture_output=True, text=True, timeout=300,
                            env=child_env(WARP_CACHE_PATH=str(tmp_path / "cache")))
    assert result.returncode == 0, result.stderr
    answers = [line for line in result.stdout.splitlines() if line in ("True", "False")]
    assert answers == ["True", "False", "True"], result.stdout


def test_compiling_notice_once_on_stderr(monkeypatch, capsys):
    from foam_warp import preflight

    scene = load_scene(Path(__file__).parents[1] / "scenes" / "dam_break.yaml")
    monkeypatch.setattr(preflight, "kernel_cache_is_cold", lambda device: True)
    preflight.announce(scene, "cpu")
    captured = capsys.readouterr()
    assert captured.err == "compiling kernels (first run only)...\n" and captured.out == ""
    monkeypatch.setattr(preflight, "kernel_cache_is_cold", lambda device: False)
    preflight.announce(scene, "cpu")
    assert capsys.readouterr().err == ""
    network = load_scene(Path(__file__).parents[1] / "scenes" / "two_boxes.yaml")
    preflight.announce(network, "cpu")
    assert "--set denoiser.kind=adaptive" in capsys.readouterr().err
    preflight.announce(network, "cuda:0")
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("text, words", [
    ("seed: " + "1" * 5000 + "\n", "cannot read"),            # beyond Python's int-string limit
    ("seed: !!timestamp 2001-13-45\n", "as timestamp (month must be in 1..12)"),
    ("seed: !!float abc\n", "as float"),
    ("seed: !!int abc\n", "as int"),
    ("seed: !!bool abc\n", "as bool"),
    ("name: !!python/object:os.system x\n", "could not determine a constructor"),
    ("1: 2\n", "a key must be a name"),
    ("? [a, b]\n: 1\n", "a key must be a name"),
    ("a: &x 1\nb: &x 2\n", "duplicate anchor"),
    ('output: {dir: "\\ud800"}\n', "output.dir: must be valid Unicode text"),
])
def test_odd_yaml_is_a_scene_error(tmp_path, text, words):
    from foam_warp.scene.errors import SceneError

    scene = TINY.replace("name: tiny\n", text) if text.startswith("name:") else TINY + text
    (tmp_path / "odd.yaml").write_text(scene)
    with pytest.raises(SceneError) as info:
        load_scene(tmp_path / "odd.yaml")
    assert words in str(info.value).splitlines()[0], str(info.value)


def test_output_check_leaves_a_full_folder_alone(tmp_path):
    from foam_warp.preflight import check_output_path

    full = tmp_path / "results"
    full.mkdir()
    (full / "keep.txt").write_text("precious")
    os.utime(full, ns=(1, 1))
    check_output_path(full, "tiny", "tiny.yaml")
    assert full.stat().st_mtime_ns == 1 and sorted(p.name for p in full.iterdir()) == ["keep.txt"]
    check_output_path(tmp_path / "new" / "deeper", "tiny", "tiny.yaml")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]  # the probe is gone
