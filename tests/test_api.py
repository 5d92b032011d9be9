"""The curated API of `import fgslam`: every name resolves to a documented object, the import alone stays light,
and the README's Python example uses nothing else."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

import fgslam

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.parametrize("name", fgslam.__all__)
def test_every_api_name_resolves_to_a_documented_object(name):
    obj = getattr(fgslam, name)
    assert (obj.__doc__ or "").strip(), f"fgslam.{name} has no docstring"


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        fgslam.nope  # noqa: B018


def test_importing_fgslam_loads_neither_torch_nor_numba():
    code = "import sys, fgslam; print(any(m in sys.modules for m in ('torch', 'numba', 'gtsam')))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() \
        == "False"


def test_the_readmes_python_example_uses_only_the_curated_api():
    section = README.read_text().split("## From Python", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python", 1)[1].split("```", 1)[0]
    assert "import fgslam\n" in code and not re.search(r"^\s*from fgslam|import fgslam\.", code, re.M)
    used = set(re.findall(r"fgslam\.(\w+)", code))
    assert used and used <= set(fgslam.__all__), used - set(fgslam.__all__)
