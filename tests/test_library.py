"""`streamer` as a library: the README's snippet, run as written, gives what `artistream run` gives; the
live estimate it reads follows the open segment."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_snippet() -> str:
    section = README.read_text().split("## As a library", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    from streamer.sources import open_source
    from streamer.synth import generate

    return open_source(generate(tmp_path_factory.mktemp("lib") / "door", scene="kitchen", preset="easy", seed=3,
                                frames=150, size=(320, 240), progress=False))


@pytest.mark.slow
def test_readme_snippet_gives_the_cli_results(seq, tmp_path, capsys):
    """A live camera has no ground-truth hand masks: the snippet's frames carry none, and its results are
    those of `run --hands skin` on the same frames."""
    from streamer.cli import main

    camera = ((f.timestamp, f.rgb, f.depth, f.T_wc) for f in (seq[i] for i in range(len(seq))))
    scope = {"camera": camera, "K": seq.K}
    exec(compile(readme_snippet(), "README.md", "exec"), scope)
    printed = [json.loads(json.dumps(r.to_json())) for r in scope["stream"].results]
    assert printed and capsys.readouterr().out.count("'segment'") == len(printed)

    out = tmp_path / "cli.json"
    assert main(["--quiet", "run", str(seq.path), "--hands", "skin", "--results", str(out)]) == 0
    cli = [{k: v for k, v in a.items() if k != "map"} for a in json.loads(out.read_text())["articulations"]]
    assert len(cli) == len(printed)
    for a, b in zip(printed, cli, strict=True):
        assert a["segment"] == b["segment"] and a["type"] == b["type"] and a["evidence"] == b["evidence"]
        assert np.allclose(a["axis"], b["axis"], atol=1e-9) and np.allclose(a["origin"], b["origin"], atol=1e-9)


@pytest.mark.slow
def test_live_estimate_follows_the_open_segment(seq):
    """`stream.estimate` is the open segment's latest live joint: None before it opens, each chunk
    update's estimate while it is open, None again once its result is out."""
    from streamer import ArtiStream, load_config

    stream = ArtiStream.from_config(load_config(), has_hand_masks=True)
    seen, last = [], None
    for i in range(len(seq)):
        out = stream.step(seq[i])  # with the generator's hand masks
        if out.back.estimate is not None:
            last = out.back.estimate
        if out.back.results:
            assert stream.estimate is None
            last = None
        elif out.segment_id is None:
            assert stream.estimate is None
        else:
            assert stream.estimate is last
        if stream.estimate is not None:
            seen.append(stream.estimate)
    stream.finish()
    assert seen, "no live estimate while the door was opened"
    truth = next(iter(seq.gt.axes.values()))
    assert np.degrees(np.arccos(abs(seen[-1].axis @ truth.axis))) < 5.0
