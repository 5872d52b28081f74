"""The loop diagram draws, and the committed docs/figures/loop-diagram.svg is what `draw` writes now."""

from pathlib import Path

import matplotlib
import pytest

from bench.report.loop_diagram import draw

COMMITTED = Path(__file__).resolve().parent.parent / "docs" / "figures" / "loop-diagram.svg"


def test_draw_writes_a_non_empty_svg(tmp_path):
    out = draw(tmp_path / "loop.svg")
    text = out.read_text(encoding="utf-8")
    assert len(text) > 1000
    assert text.lstrip().startswith("<?xml") and "<svg" in text and text.rstrip().endswith("</svg>")


def test_draw_is_deterministic_and_matches_the_committed_figure(tmp_path):
    first, second = draw(tmp_path / "a.svg").read_bytes(), draw(tmp_path / "b.svg").read_bytes()
    assert first == second
    if COMMITTED.read_bytes() != first:
        # Text is drawn as paths, so another matplotlib version may place glyphs differently.
        pytest.fail(f"docs/figures/loop-diagram.svg differs from draw()'s output with matplotlib "
                    f"{matplotlib.__version__}: regenerate it with "
                    "`python -c \"from bench.report.loop_diagram import draw; draw('docs/figures/loop-diagram.svg')\"`")
