"""The fuzz harness at small size: 16 hostile cases (every family at least once, seed fixed), run
as real processes; every one must keep the command line's promise (exit status, one error line,
no traceback or signal, nothing outside the output folder touched, no lost file)."""
import json

from benchmarks import fuzz
from benchmarks.fuzz_cases import FAMILIES, generate

CASES = 16


def test_small_run_covers_every_family():
    assert {c.family for c in generate(CASES, 0)} == set(FAMILIES)


def test_fuzz_small_run_keeps_every_promise(tmp_path):
    report = tmp_path / "fuzz.json"
    code = fuzz.main(["--cases", str(CASES), "--seed", "0", "--jobs", "2", "--out", str(tmp_path / "work"),
                      "--report", str(report)])
    doc = json.loads(report.read_text())
    assert doc["cases"] == CASES and set(doc["families"]) == set(FAMILIES)
    failures = "\n".join(f"{f['case']} [{f['variant']}]: {'; '.join(f['problems'])}\n    {f['command']}\n"
                         f"    stderr: {f['stderr_tail'][-300:]!r}" for f in doc["failures"])
    assert doc["failed"] == 0 and code == 0, f"{doc['failed']} of {CASES} cases failed:\n{failures}"
