"""The documents say what the code does: the defaults tables agree with the one parameter table,
docs/parameters.md is what tools/parameters_doc.py writes, the README stays a front door, and
every file the folder READMEs should name is named."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from skeleton_blobs.backend.parameters import PARAMETERS

from conftest import REPO


def _numbers(cell: str) -> list:
    return [float(x) for x in re.findall(r"(?<![\w.])\d+(?:\.\d+)?(?![\w.])", cell)]


def test_parameters_md_is_generated_from_the_table():
    sys.path.insert(0, str(REPO / "tools"))
    try:
        import parameters_doc
    finally:
        sys.path.pop(0)
    assert (REPO / "docs" / "parameters.md").read_text() == parameters_doc.render(), \
        "docs/parameters.md is stale: run python tools/parameters_doc.py"


@pytest.mark.parametrize("doc,keys_column,default_column", [("docs/scene-format.md", 0, 2), ("docs/math.md", 1, 2)])
def test_the_defaults_tables_agree_with_the_parameter_table(doc, keys_column, default_column):
    """Every row of the docs' defaults tables that names deformation parameters gives their
    defaults in the table's order."""
    checked = set()
    for line in (REPO / doc).read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) <= default_column or not line.startswith("|"):
            continue
        keys = re.findall(r"`(\w+)`", cells[keys_column])
        if not keys or not all(k in PARAMETERS and k not in ("radius", "stiffness", "influence") for k in keys):
            continue
        values = _numbers(cells[default_column])[:len(keys)]
        assert values == [PARAMETERS[k].default for k in keys], (doc, line)
        checked.update(keys)
    assert checked >= {"c", "m", "h", "iso", "kappa", "a"}, (doc, checked)


def test_the_readme_is_a_front_door():
    text = (REPO / "README.md").read_text()
    words = len(re.sub(r"```.*?```", "", text, flags=re.S).split())
    assert words <= 1000, f"README.md has {words} words"
    for doc in re.findall(r"\]\((docs/[\w./-]+\.md)\)", text):
        assert (REPO / doc).is_file(), doc


@pytest.mark.parametrize("folder", ["backend", "addon"])
def test_the_folder_readmes_name_every_file(folder):
    readme = (REPO / folder / "README.md").read_text()
    tracked = subprocess.run(["git", "ls-files", "-co", "--exclude-standard", folder], cwd=REPO, capture_output=True,
                             text=True, check=True).stdout.split()
    files = sorted({str(Path(f).relative_to(folder)) for f in tracked if f.endswith(".py")})
    missing = [f for f in files if Path(f).name != "__init__.py" and f not in readme]
    assert not missing, f"{folder}/README.md does not name {missing}"
