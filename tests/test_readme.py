"""The README's examples run, and CI runs the README's test command verbatim."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_python_examples_run():
    # The library examples; the file and command-line sessions are run by test_cli.py.
    library_part = README.split("## Files and conventions", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", library_part, flags=re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, "README.md", "exec"), namespace)
    hr = namespace["hr"]
    # The example's claims: telescoping is exact on the clean map, least squares was chosen.
    assert float(hr.rmse_modulo_null_space(namespace["exact"].height, namespace["height"], namespace["disc"])) < 1e-5
    assert namespace["robust"].method == "fft"
    assert namespace["gradient"].shape == (64, 64, 3)


def test_ci_runs_the_readme_test_command():
    quick_start = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r"```bash\n(.*?)\n```", quick_start, flags=re.S)
    assert len(commands) == 2, "the quick start has exactly two commands"
    install_and_demo, install_and_test = commands
    assert "heightrecon demo" in install_and_demo
    assert install_and_test in (ROOT / ".ci" / "run").read_text()
