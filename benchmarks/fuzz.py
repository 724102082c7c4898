"""A fuzz harness for the command line: hostile scenes and damaged files, run as real processes,
each checked against what the README promises a user.

``python -m benchmarks.fuzz [--cases N] [--seed S] [--out DIR] [--jobs J] [--timeout T] [--report PATH]``
deals N cases (default 120) round-robin over the families of ``benchmarks.fuzz_cases`` (scene
mutations, extreme numbers, hostile structure, degenerate geometry, several problems in one
file, scenes that should warn, odd but valid scenes, careless command lines, damaged water
caches, records, restart checkpoints and denoiser checkpoints), runs ``python -m
foam_warp.run`` for each in a folder of its own under DIR (default /tmp/foam_warp_fuzz; the
folders of failed cases are kept) and checks:

- the exit status is one the case allows (2 for a mistake found before simulating, 1 only for
  a damaged cache frame found mid-run, 0 for a scene that should run, 3 for a blow-up);
- stderr: a failure is exactly one line starting with ``error: ``; a run prints only
  ``warning: ``, ``note: `` and ``resuming from`` lines (and at least one warning where the
  case wants a word);
  the progress bar is turned off (``TQDM_DISABLE``), the first-run compiling notice is allowed;
- no ``Traceback``, no death by a signal, no run past the time bound (a hang fails);
- nothing in the case's folder outside its output folder changes (sizes, mtimes, hashes); a
  refused run creates no output folder and leaves an earlier one byte for byte as it was; an
  earlier run's folder keeps every file it had (a newer checkpoint may replace an older one;
  ``--overwrite`` may replace the files the run wrote, never the user's own file), and no file
  appears under ``frames/`` or ``checkpoints/`` that a run does not name so.

The damaged-file families copy one earlier run (made once per harness run, 3 frames, USD and a
checkpoint at frame 2). It prints ``fuzz: N cases, P passed, F failed`` and writes a JSON report
(default benchmarks/results/fuzz.json: counts per family, each failure with its command, exit
status, problems and stderr tail). Exit status 0 when every case passed, 1 otherwise.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

from .fuzz_cases import FAMILIES, generate
from .fuzz_cases.common import (BASE_RUN, BASE_SCENE, BASE_TEXT, CHECKPOINT, EXITS, USER_FILE, Case, Context,
                                 write_files)

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "benchmarks" / "results" / "fuzz.json"
COMPILING = "compiling kernels (first run only)..."
RUN_LINES = ("warning: ", "note: ", "resuming from ")
"""The lines a run that ends well may print on stderr (a refusal prints its error line alone)."""
CUDA_NOTICE = "Warp CUDA warning: Could not find or load the NVIDIA CUDA driver"
RUN_NAMES = re.compile(r"^(\d{4,}\.(usdc|npz|exr|png)|\d{4,}_[A-Z]\.png|manifest\.usda)$")
"""The names a run gives the files in ``frames/``, ``checkpoints/``, ``maps/`` and ``preview/``."""
STDERR_TAIL = 1200


def child_env() -> dict:
    """The environment of a user's shell, with this checkout first on the module path and the
    progress bar off (it writes to stderr). Python's warnings stay on: a stray one is a finding."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    env["TQDM_DISABLE"] = "1"
    return env


def cli(args: list, cwd: Path, timeout: float) -> tuple[int | None, str, str, float]:
    """``python -m foam_warp.run *args`` in ``cwd``: (exit status or None on timeout, stdout,
    stderr, seconds). A run past ``timeout`` is killed with its process group."""
    start = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "foam_warp.run", *args], cwd=cwd, env=child_env(),
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        code = proc.returncode
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out, err = proc.communicate()
        code = None
    text = lambda b: b.decode("utf-8", "replace")
    return code, text(out), text(err), time.monotonic() - start


# ---------------------------------------------------------------------------------------------
# Snapshots

def snapshot(folder: Path) -> dict:
    """relative path -> (kind, size, mtime_ns, sha256 or link target), links not followed."""
    found = {}
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in dirnames + filenames:
            path = Path(dirpath) / name
            rel = path.relative_to(folder).as_posix()
            st = path.lstat()
            if path.is_symlink():
                found[rel] = ("link", 0, st.st_mtime_ns, os.readlink(path))
            elif path.is_dir():
                found[rel] = ("dir", 0, 0, "")
            else:
                found[rel] = ("file", st.st_size, st.st_mtime_ns, _sha256(path))
        dirnames[:] = [d for d in dirnames if not (Path(dirpath) / d).is_symlink()]
    return found


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    except OSError as e:
        return f"unreadable: {e}"
    return h.hexdigest()


def _under(rel: str, top: str) -> bool:
    return rel == top or rel.startswith(top + "/")


def _newest_checkpoint(snap: dict, out: str) -> int:
    numbers = [int(m.group(1)) for rel in snap for m in [re.match(re.escape(out) + r"/checkpoints/(\d+)\.npz$", rel)] if m]
    return max(numbers, default=-1)


def compare(case: Case, before: dict, after: dict, code: int | None) -> list[tuple[str, str]]:
    """The problems of the files: (category, text)."""
    out = case.out
    problems = []
    outside_b = {k: v for k, v in before.items() if not _under(k, out)}
    outside_a = {k: v for k, v in after.items() if not _under(k, out)}
    changed = sorted(k for k in outside_b.keys() | outside_a.keys() if outside_b.get(k) != outside_a.get(k))
    if changed:
        what = [f"{k} ({'removed' if k not in outside_a else 'new' if k not in outside_b else 'changed'})" for k in changed]
        problems.append(("touched", "outside the output folder: " + ", ".join(what[:6])
                         + (f" and {len(what) - 6} more" if len(what) > 6 else "")))
    inside_b = {k: v for k, v in before.items() if _under(k, out)}
    inside_a = {k: v for k, v in after.items() if _under(k, out)}
    content = lambda v: (v[0], v[1], v[3])
    if not inside_b:
        if code == 2 and inside_a:
            problems.append(("created", f"refused, but {out}/ was created ({len(inside_a)} entries)"))
    elif code == 2:
        differ = sorted(k for k in inside_b.keys() | inside_a.keys()
                        if k not in inside_a or k not in inside_b or content(inside_b[k]) != content(inside_a[k]))
        if differ:
            problems.append(("touched", f"refused, but the earlier {out}/ changed: " + ", ".join(differ[:6])))
    else:
        overwrite = "--overwrite" in case.args
        newest = _newest_checkpoint(inside_a, out)
        lost = []
        for k, v in inside_b.items():
            if k in inside_a:
                continue
            m = re.match(re.escape(out) + r"/checkpoints/(\d+)\.npz$", k)
            if overwrite or (m and int(m.group(1)) < newest):
                continue
            lost.append(k)
        user = f"{out}/{USER_FILE}"
        if user in inside_b and (user not in inside_a or content(inside_a[user]) != content(inside_b[user])):
            lost.insert(0, user)
        if lost:
            problems.append(("lost", f"the earlier {out}/ lost or renamed: " + ", ".join(lost[:6])))
    stray = [k for k in inside_a if k not in inside_b and inside_a[k][0] != "dir"
             and re.match(re.escape(out) + r"/(frames|checkpoints|maps|preview)/", k)
             and not RUN_NAMES.match(k.rsplit("/", 1)[1])]
    if stray:
        problems.append(("stray", "files a run does not name so: " + ", ".join(sorted(stray)[:6])))
    return problems


# ---------------------------------------------------------------------------------------------
# Judging one case

def judge(case: Case, code: int | None, stdout: str, stderr: str, seconds: float, timeout: float,
          folder: Path) -> list[tuple[str, str]]:
    """The problems of a finished case (empty: it kept the promise): (category, text)."""
    problems = []
    if code is None:
        return [("timeout", f"still running after {timeout:g} s (killed)")]
    if code < 0:
        name = signal.Signals(-code).name if -code in signal.Signals._value2member_map_ else str(-code)
        problems.append(("signal", f"died by {name}"))
    for needle in ("Traceback", "Fatal Python error", "Segmentation fault", "core dumped"):
        if needle in stderr or needle in stdout:
            line = next((l for l in stderr.splitlines()[::-1] if l.strip()), "")
            problems.append(("traceback", f"{needle}: {line[:200]}"))
            break
    allowed = EXITS[case.expect]
    if code >= 0 and code not in allowed:
        problems.append(("exit", f"exit {code}, expected {' or '.join(map(str, sorted(allowed)))}"))
    lines = [l for l in stderr.splitlines() if l.strip() and l.strip() != COMPILING]
    cuda = [l for l in lines if l.startswith(CUDA_NOTICE)]
    asks_cuda = any(a == "--device" and b.startswith("cuda") for a, b in zip(case.args, case.args[1:]))
    if cuda and asks_cuda:   # Warp's line where the user asked for CUDA: their answer, not noise
        lines = [l for l in lines if not l.startswith(CUDA_NOTICE)]
    elif cuda:   # Warp's own line on a CPU run: a finding of its own, kept apart from the rest
        problems.append(("cuda_notice", f"Warp's CUDA driver line on a CPU run: {cuda[0][:120]!r}"))
        lines = [l for l in lines if not l.startswith(CUDA_NOTICE)]
    if code in (1, 2, 3):
        if len(lines) != 1:
            first = next((l for l in lines if not l.startswith("error: ")), lines[0] if lines else "")
            problems.append(("stderr", f"{len(lines)} stderr lines, not one (e.g. {first[:160]!r})"))
        if not any(l.startswith("error: ") for l in lines[:1]):
            problems.append(("stderr", f"the first stderr line does not start with 'error: ': {lines[0][:160] if lines else ''!r}"))
        if code == 3 and lines and not lines[-1].startswith("error: blow-up"):
            problems.append(("stderr", "exit 3 without 'error: blow-up'"))
    elif code == 0:
        odd = [l for l in lines if not l.startswith(RUN_LINES)]
        if odd:
            problems.append(("stderr", f"a run printed {len(odd)} line(s) that are not warnings: {odd[0][:160]!r}"))
        if case.expect.endswith("warn") and not any(l.startswith("warning: ") for l in lines):
            problems.append(("silent", "ran without a warning" + (" (or a refusal)" if case.expect != "warn" else "")))
        summary = folder / case.out / "run.json"
        try:
            status = json.loads(summary.read_text()).get("status")
        except (OSError, ValueError, AttributeError):
            status = None
        if status != "complete":
            problems.append(("incomplete", f"exit 0 but {case.out}/run.json status is {status!r}"))
    return problems


def command_line(case: Case) -> list[str]:
    args = [*map(str, case.args)]
    return args if "--device" in args else [*args, "--device", "cpu"]


def run_case(index: int, case: Case, work: Path, ctx: Context, timeout: float, keep: bool) -> dict:
    folder = work / "cases" / f"{index:04d}-{case.family}"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    rng = random.Random(f"setup:{index}:{case.variant}")
    write_files(folder, case.files)
    result = {"case": f"{index:04d}-{case.family}", "family": case.family, "variant": case.variant,
              "expect": case.expect, "folder": str(folder)}
    args = command_line(case)
    result["command"] = f"cd {shlex.quote(str(folder))} && python -m foam_warp.run " + shlex.join(args)
    try:
        if case.setup is not None:
            case.setup(folder, ctx, rng)
    except Exception as e:   # a harness bug, not a finding: reported as such
        result.update(exit=None, problems=[("harness", f"setup failed: {type(e).__name__}: {e}")], stderr_tail="")
        return result
    before = snapshot(folder)
    code, stdout, stderr, seconds = cli(args, folder, timeout)
    after = snapshot(folder)
    problems = judge(case, code, stdout, stderr, seconds, timeout, folder) + compare(case, before, after, code)
    result.update(exit=code, seconds=round(seconds, 2), problems=problems, stderr_tail=stderr[-STDERR_TAIL:])
    if not problems and not keep:
        shutil.rmtree(folder, ignore_errors=True)
    return result


def make_base(work: Path, timeout: float) -> Path:
    """The earlier run the damaged-file cases copy: the base scene, 3 frames, a checkpoint at 2."""
    base = work / "base"
    if base.exists():
        shutil.rmtree(base)
    base.mkdir(parents=True)
    (base / BASE_SCENE).write_text(BASE_TEXT)
    code, _, err, _ = cli([BASE_SCENE, "--device", "cpu", "--out", BASE_RUN], base, max(timeout, 600))
    run = base / BASE_RUN
    if code != 0 or not (run / CHECKPOINT).is_file():
        raise SystemExit(f"fuzz: the base run failed (exit {code}): {err[-800:]}")
    return run


def summarise(results: list[dict], seed: int, jobs: int, timeout: float, wall: float) -> dict:
    families = {name: {"cases": 0, "passed": 0, "failed": 0} for name in FAMILIES}
    causes = {}
    for r in results:
        f = families[r["family"]]
        f["cases"] += 1
        f["passed" if not r["problems"] else "failed"] += 1
        for cat in sorted({c for c, _ in r["problems"]}):
            causes[cat] = causes.get(cat, 0) + 1
    failures = [{"case": r["case"], "family": r["family"], "variant": r["variant"], "expect": r["expect"],
                 "command": r["command"], "exit": r["exit"],
                 "problems": [f"{c}: {t}" for c, t in r["problems"]], "stderr_tail": r["stderr_tail"]}
                for r in results if r["problems"]]
    passed = sum(1 for r in results if not r["problems"])
    return {"cases": len(results), "passed": passed, "failed": len(results) - passed, "seed": seed, "jobs": jobs,
            "timeout_s": timeout, "wall_s": round(wall, 1), "families": families,
            "failures_by_cause": dict(sorted(causes.items())), "failures": failures}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.fuzz", description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=120, help="number of cases, dealt round-robin over the families")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="/tmp/foam_warp_fuzz", help="working folder (the failed cases' folders stay)")
    p.add_argument("--jobs", type=int, default=2, help="cases run at once")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds a case may run")
    p.add_argument("--report", default=str(REPORT), help="the JSON report")
    p.add_argument("--families", help="comma-separated family names (default all)")
    p.add_argument("--keep", action="store_true", help="keep the folders of passed cases too")
    args = p.parse_args(argv)
    from tqdm import tqdm

    cases = generate(args.cases, args.seed)
    if args.families:
        wanted = set(args.families.split(","))
        unknown = wanted - set(FAMILIES)
        if unknown:
            p.error(f"unknown families: {', '.join(sorted(unknown))} (known: {', '.join(FAMILIES)})")
        cases = [c for c in cases if c.family in wanted]
    work = Path(args.out).resolve()
    if (work / "cases").exists():
        shutil.rmtree(work / "cases")
    work.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    ctx = Context(make_base(work, args.timeout) if any(c.needs_base for c in cases) else None)
    results = []
    with ThreadPoolExecutor(max(1, args.jobs)) as pool, tqdm(total=len(cases), desc="fuzz", unit="case") as bar:
        futures = [pool.submit(run_case, i, c, work, ctx, args.timeout, args.keep) for i, c in enumerate(cases)]
        for future in as_completed(futures):
            results.append(future.result())
            bar.update(1)
            bar.set_postfix_str(f"{sum(1 for r in results if r['problems'])} failed", refresh=False)
    results.sort(key=lambda r: r["case"])
    doc = summarise(results, args.seed, args.jobs, args.timeout, time.monotonic() - start)
    report = Path(args.report)
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(json.dumps(doc, indent=1, ensure_ascii=True) + "\n")
    for f in doc["failures"]:
        print(f"FAILED {f['case']} [{f['variant']}]: {'; '.join(f['problems'])}", file=sys.stderr)
    print(f"fuzz: {doc['cases']} cases, {doc['passed']} passed, {doc['failed']} failed")
    return 0 if doc["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
