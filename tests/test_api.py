"""The public Python API (docs/api.md) keeps its import paths: every name the document lists
imports from where it says, and its examples run."""

import importlib
import re

import numpy as np
import pytest

from conftest import REPO


def documented():
    """(module, name) for every name of docs/api.md's table."""
    out = []
    for line in (REPO / "docs" / "api.md").read_text().splitlines():
        m = re.match(r"\| `(skeleton_blobs[\w.]*)` \| (.+) \|$", line)
        if m:
            names = re.findall(r"`(\w+)`", m.group(2))
            out += [(m.group(1), n) for n in names]
    return out


def test_the_table_lists_the_main_names():
    names = set(documented())
    assert ("skeleton_blobs.backend", "Renderer") in names and ("skeleton_blobs.backend.scene", "Scene") in names
    assert len(names) > 50


@pytest.mark.parametrize("module,name", documented())
def test_every_documented_name_imports_from_its_module(module, name):
    assert hasattr(importlib.import_module(module), name), f"{module}.{name}"


def test_the_read_back_example_takes_any_size(renderer):
    from skeleton_blobs.backend.bench import generate_scene

    frames = [generate_scene(5, 2, 40, 30), generate_scene(5, 2, 40, 30, frame=1), generate_scene(5, 2, 24, 16)]
    buffers = None
    for scene in frames:
        buffers = renderer.host_buffers(scene.render.width, scene.render.height, rgba_only=True, reuse=buffers)
        rgba = renderer.render(scene, rgba_only=True, into=buffers).rgba
        assert rgba.shape == (scene.render.height, scene.render.width, 4)
        assert np.array_equal(rgba, renderer.render(scene, rgba_only=True).rgba)
