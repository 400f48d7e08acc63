"""Render a picture of each sample scene for the README (docs/images/NAME.png), with the project itself.

    python tools/render_readme_images.py      (bpy needed; runs each scene in its own process)
"""

import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENES = {"two_points": 24, "point_line": 24, "paper_mixed": 24, "dual_layer": 24, "lit_shot": 24}


def main():
    out = ROOT / "docs" / "images"
    out.mkdir(parents=True, exist_ok=True)
    for name, frame in SCENES.items():
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run([sys.executable, "-m", "skeleton_blobs", "render",
                            str(ROOT / "sample_scenes" / f"{name}.blend"),
                            "--out", tmp, "--frames", str(frame), "--png"], check=True)
            os.replace(Path(tmp) / f"frame_{frame:04d}.png", out / f"{name}.png")
        print(out / f"{name}.png")


if __name__ == "__main__":
    main()
