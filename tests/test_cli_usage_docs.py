"""The Python examples of docs/usage.md run as written."""

import re
from pathlib import Path

import pytest

USAGE = Path(__file__).resolve().parents[1] / "docs" / "usage.md"
BLOCKS = re.findall(r"```python\n(.*?)```", USAGE.read_text(), flags=re.S)


def test_usage_has_the_two_examples():
    assert len(BLOCKS) == 2
    assert "SPMOLoss" in BLOCKS[0] and "TwinMetaHook" in BLOCKS[1]


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_usage_example_runs(index, capsys):
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small batches: one thread is fastest on a shared CI machine
    try:
        namespace = {"__name__": f"usage_example_{index}"}
        exec(compile(BLOCKS[index], f"docs/usage.md[python block {index}]", "exec"), namespace)
    finally:
        torch.set_num_threads(threads)
    out = capsys.readouterr().out
    if index == 0:
        assert re.search(r"validation: weighted -?\d+\.\d+, open-loop H=10 -?\d+\.\d+", out)
        assert float(namespace["loss_fn"].alpha) == pytest.approx(0.6)
    else:
        assert namespace["twins"].epoch == 3
        alpha = namespace["hook"].last_stats["alpha_mean"]
        assert 0.0 < alpha < 1.0 and f"{alpha:.3f}" in out
