"""The one progress helper: a line per tenth of the work on a log stream, the count, the rate."""

import io

from qsne_jax.logs.progress import Progress


def test_non_terminal_stream_gets_a_line_per_tenth_and_the_last():
    out = io.StringIO()
    bar = Progress(40, desc="eval office", stream=out)
    for i in range(40):
        bar.update(1, f"seed {i}")
    bar.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 11  # deciles 0..9 and the end, not 40 lines
    assert lines[-1].startswith("eval office [" + "#" * 30 + "] 40/40") and lines[-1].endswith("seed 39")
    assert "\r" not in out.getvalue()


def test_disabled_and_empty_are_silent_and_do_not_divide_by_zero():
    out = io.StringIO()
    Progress(5, stream=out, enabled=False).update(5)
    bar = Progress(0, stream=out, enabled=False)
    bar.update()
    assert out.getvalue() == ""
    Progress(0, desc="none", stream=out).update()
    assert "1/0" in out.getvalue()
