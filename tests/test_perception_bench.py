"""`python -m soma_drake.bench perception`: the --palette, --views and target options are
checked before the run (one line on stderr, exit 2), and a small run reports what the
judging asks for."""

import pytest

from soma_drake.bench.__main__ import main


def run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:
        code = e.code
    out, err = capsys.readouterr()
    return code, out, err.splitlines()


def _write(tmp_path, text):
    p = tmp_path / "paint.yaml"
    p.write_text(text)
    return str(p)


GOOD = "".join(f"{n}: [0.{k + 1}, 0.5, 0.9]\n" for k, n in enumerate("VLTZABP"))


@pytest.mark.parametrize("argv,needle", [
    (["--views", "0"], "argument --views: expected 1..9 or one of survey, top, top3, top5, got '0'"),
    (["--views", "ten"], "argument --views: expected 1..9"),
    (["--extra-views", "-1"], "argument --extra-views: expected a whole number >= 0"),
    (["--assemblies", "x"], "argument --assemblies: expected a whole number >= 0"),
    (["--repeat", "0"], "argument --repeat"),
    (["--palette", "/nonexistent/p.yaml"], "argument --palette: palette file '/nonexistent/p.yaml'"),
])
def test_bad_arguments_are_one_line(argv, needle, capsys):
    code, out, err = run(["perception", *argv], capsys)
    assert code == 2 and len(err) == 1 and out == "", (code, out, err)
    assert needle in err[0], err[0]


@pytest.mark.parametrize("text,needle", [
    ("V: [1, 0, 0]\n", "no colour for piece 'L'"),
    (GOOD + "Q: [0, 0, 0]\n", "unknown piece 'Q'"),
    (GOOD.replace("[0.1, 0.5, 0.9]", "[2, 0, 0]"), "colour of 'V' must be 3 numbers in 0..1"),
    ("- 1\n- 2\n", "expected a mapping"),
])
def test_bad_palette_files_are_one_line(tmp_path, text, needle, capsys):
    code, out, err = run(["perception", "--palette", _write(tmp_path, text)], capsys)
    assert code == 2 and len(err) == 1 and out == "", (code, out, err)
    assert needle in err[0], err[0]


def test_small_run_with_a_palette_file_and_three_target_views(tmp_path, capsys):
    saved = tmp_path / "learned.yaml"
    code, out, _ = run(["perception", "--scenes", "1", "--shapes", "bridge", "--assemblies", "1",
                        "--views", "top3", "--palette", _write(tmp_path, GOOD),
                        "--save-palette", str(saved), "--repeat", "2"], capsys)
    assert code == 0
    assert "palette learned from one depth+colour survey" in out and saved.exists()
    assert "One 20-degree oblique wrist view" in out
    assert "views: top3 of the survey's nine" in out
    assert "best of 2 per view (ms)" in out
    # Under every palette: no block typed wrongly without a flag, no empty cell seen.
    assert out.count("wrong type or orientation, unflagged   0") == 3
    assert "wrong, unflagged                     0" in out
    assert "empty cells claimed as seen: 0" in out
