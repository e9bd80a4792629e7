"""The Python example of docs/planning.md runs as written."""

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "planning.md"


def test_planning_example_runs(capsys):
    (block,) = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    import torch

    threads = torch.get_num_threads()
    try:
        exec(compile(block, "docs/planning.md[python]", "exec"), {"__name__": "planning_doc"})
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    assert "imagined: (100, 10) (trajectories, steps); calls: 10" in out
    assert "real steps: 20" in out
    assert re.search(r"planning: \d+\.\d ms per real step", out)
