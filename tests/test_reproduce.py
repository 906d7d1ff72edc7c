"""``pgjax reproduce``: the claim table, its report and its door. The cheap claims run here and the
whole ``--fast`` report by hand (it takes minutes); each claim's reference is independent of the
code it checks (scipy, jax.grad, finite differences, pgjax.lecture.exact)."""
import json

from pgjax.studies import reproduce
from pgjax.cli import main


def test_cheap_claims_write_a_report_row_each_with_its_command_and_a_json_record(tmp_path, capsys):
    names = ["riccati", "ddp_linear", "notation"]
    assert main(["reproduce", "--fast", "--only", ",".join(names), "--out", str(tmp_path), "--cache", ""]) == 0
    text = (tmp_path / "REPORT.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "--only" in ln]
    assert len(rows) == len(names)
    for n, row in zip(names, rows):
        assert f"`pgjax reproduce --only {n} --fast`" in row
        assert row.count(" | ") == 6                                        # seven cells
    verdicts = {n: r.split("**")[1] for n, r in zip(names, rows)}
    assert verdicts == {"riccati": "holds", "ddp_linear": "holds", "notation": "erratum"}, verdicts
    assert "Possible transcription artefacts" in text and "Checked elsewhere" not in text
    assert "every claim checked" in capsys.readouterr().out
    rec = json.loads((tmp_path / "REPORT.json").read_text())
    assert [r["name"] for r in rec["rows"]] == names and rec["fast"] is True
    assert rec["command"] == f"pgjax reproduce --fast --only {','.join(names)} --out {tmp_path}" and rec["commit"]


def test_a_row_s_figure_and_note_are_rendered_under_the_table():
    row = dict(name="x", section="§1", equation="Eq. 1", claim="a claim", reference="r", measured="m",
               verdict=reproduce.HOLDS, figure="x.png", note="a note", seconds=1.0)
    text = reproduce.report([row], fast=False, header="H")
    assert "![x](x.png)" in text and "- **x**: a note" in text and "| a claim | §1 |" in text


def test_every_claim_names_its_section_equation_and_claim():
    for name, c in reproduce.CLAIMS.items():
        assert c.section.startswith("§") and c.equation and c.claim and callable(c.run), name


def test_an_unknown_claim_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["reproduce", "--only", "riccati,nope", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown claim(s) nope" in err[0]
    assert not (tmp_path / "r").exists()


def test_a_failing_claim_is_reported_as_an_error_row_and_the_others_go_on(monkeypatch):
    def broken(fast, out=""):
        raise RuntimeError("boom")
    monkeypatch.setitem(reproduce.CLAIMS, "broken", reproduce.Claim("§0", "none", "a broken row", broken))
    out = reproduce.run(["broken", "riccati"], fast=True, progress=None)
    assert [r["verdict"] for r in out] == ["error", "holds"] and "boom" in out[0]["measured"]

# Each row's planted-defect tests: tests/test_reproduce_{errata,estimators,natural}.py.
