"""The README's two set-up commands exist, and .ci/run runs the test one verbatim."""

import re
import subprocess

from _paths import ROOT


def _block(marker):
    text = (ROOT / "README.md").read_text()
    m = re.search(rf"<!-- {marker} -->\s*```sh\n(.*?)\n```", text, re.S)
    assert m, f"README has no command after <!-- {marker} -->"
    return m.group(1).strip()


def test_readme_has_exactly_two_setup_commands():
    main, test = _block("main-command"), _block("test-command")
    assert "pip install ." in main and main.split("&&")[-1].strip().startswith("dfdcal ")
    assert "pip install '.[test]'" in test and "pytest" in test


def test_ci_runs_the_readme_test_command():
    awk = re.search(r"cmd=\$\((awk .*README\.md)\)", (ROOT / ".ci/run").read_text()).group(1)
    out = subprocess.run(["bash", "-c", awk], cwd=ROOT, capture_output=True, text=True).stdout
    assert out.strip() == _block("test-command")
