"""The README's promises: its example runs, and CI runs exactly its test command."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _quick_start_commands() -> list[str]:
    section = README.split("## Quick start", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, flags=re.S).group(1)
    return [line.strip() for line in block.splitlines() if line.strip()]


def test_quick_start_is_two_commands_and_ci_runs_the_test_one_in_a_fresh_venv():
    install_and_run, install_and_test = _quick_start_commands()
    assert "torchrl-bv train" in install_and_run
    assert "pytest" in install_and_test
    ci_lines = [
        line.strip()
        for line in (ROOT / ".ci" / "run").read_text().splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    # the README's command, last and alone, inside a virtual environment made just before
    assert ci_lines[-1] == install_and_test
    assert sum(install_and_test in line for line in ci_lines) == 1
    setup = ci_lines[:-1]
    made = [i for i, line in enumerate(setup) if re.search(r"python3? -m venv ", line)]
    activate = re.compile(r"(source|\.) .*/bin/activate")
    activated = [i for i, line in enumerate(setup) if activate.match(line)]
    assert made and activated and made[0] < activated[-1]
    assert any("mktemp -d" in line for line in setup)  # never an existing environment
    assert not any("pip install" in line for line in setup)


def test_readme_example_runs(capsys):
    import torch

    block = re.search(r"```python\n(.*?)```", README, flags=re.S).group(1)
    torch.manual_seed(0)
    namespace = {"__name__": "readme_example"}
    exec(compile(block, "README.md[python]", "exec"), namespace)
    out = capsys.readouterr().out
    match = re.search(r"mean NLL (-?\d+\.\d+), worst NLL (-?\d+\.\d+)", out)
    assert match is not None
    mean, worst = map(float, match.groups())
    assert worst >= mean  # the worst sample's NLL bounds the batch mean from above
    assert float(namespace["loss_fn"].alpha) == pytest.approx(0.6)
