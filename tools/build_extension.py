"""Fetch the wheels the manifest lists and build the extension with Blender's own tool.

    python tools/build_extension.py [--out DIST] [--no-wheels] [--kernels all|cpu|none] [--validate-only]

--split-platforms gives one zip per platform (skeleton_blobs-0.1.0-linux_x64.zip, ...).
--no-wheels builds one zip without the large wheels (for an environment that already has
warp-lang and OpenEXR, e.g. the tests); it edits the manifest of a staged copy, never the repo's.
--kernels: the compiled kernels the zip ships in kernels_prebuilt/ (backend/prebuilt.py), so that
the first render does not compile: "all" (default) the CPU objects for this platform plus CUDA PTX
and CUBINs, "cpu" the CPU objects only (quick, for the tests), "none" nothing. They are compiled by
the running Python's Warp, which must be the version the manifest's wheels are.
Needs bpy (for blender_ext.py) in the running Python.
"""

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLATFORM_TAGS = {
    "manylinux_2_28_x86_64": ["--platform", "manylinux_2_28_x86_64"],
    "win_amd64": ["--platform", "win_amd64"],
    "macosx_11_0_arm64": ["--platform", "macosx_11_0_arm64"],
}


def blender_ext() -> Path:
    import bpy  # noqa: F401  (the tool ships inside the bpy wheel)

    # bpy.__file__ is <site>/bpy/<version>/scripts/modules/bpy/__init__.py
    scripts = Path(bpy.__file__).resolve().parents[2]
    hits = sorted(scripts.glob("addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        sys.exit("error: blender_ext.py not found inside the bpy package")
    return hits[-1]


def manifest_wheels(text: str):
    return re.findall(r'"\./wheels/([^"]+\.whl)"', text)


def fetch_wheels(names, folder: Path):
    folder.mkdir(parents=True, exist_ok=True)
    for name in names:
        if (folder / name).exists():
            continue
        dist, version, py, _abi, plat = name[:-4].split("-")
        pyver = "3.11" if py in ("py3", "cp311") else f"{py[2]}.{py[3:]}"
        cmd = [sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:", "-d", str(folder),
               "--python-version", pyver, *PLATFORM_TAGS[plat], f"{dist.replace('_', '-')}=={version}"]
        print("fetching", name, flush=True)
        subprocess.run(cmd, check=True)
        if not (folder / name).exists():
            sys.exit(f"error: pip did not produce {name}")


def stage(no_wheels: bool) -> Path:
    """A clean copy of the extension's files (what git tracks, plus the fetched wheels)."""
    tmp = Path(tempfile.mkdtemp(prefix="skeleton_blobs_ext_"))
    src = tmp / "skeleton_blobs"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    for f in files:
        if (ROOT / f).is_file():
            (src / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / f, src / f)
    manifest = (src / "blender_manifest.toml").read_text()
    if no_wheels:
        manifest = re.sub(r"wheels = \[[^\]]*\]\n", "", manifest)
        manifest = re.sub(r'platforms = \[[^\]]*\]\n', "", manifest)
        (src / "blender_manifest.toml").write_text(manifest)
    else:
        shutil.copytree(ROOT / "wheels", src / "wheels")
    return src


def manifest_warp_version(text: str) -> str | None:
    found = {name.split("-")[1] for name in manifest_wheels(text) if name.startswith("warp_lang-")}
    return found.pop() if len(found) == 1 else None


def build_kernels(src: Path, which: str):
    """Compile the shipped kernels into the staged copy (src/kernels_prebuilt)."""
    import warp

    wanted = manifest_warp_version((ROOT / "blender_manifest.toml").read_text())
    if wanted and wanted != warp.__version__:
        sys.exit(f"error: the manifest ships warp-lang {wanted} but this Python has {warp.__version__}; "
                 "kernels compiled here would never be used (pass --kernels none, or use that Warp)")
    cmd = [sys.executable, "-m", "skeleton_blobs", "kernels", "--build", str(src / "kernels_prebuilt")]
    if which == "cpu":
        cmd.append("--no-cuda")
    print("compiling the kernels to ship", flush=True)
    subprocess.run(cmd, check=True, cwd=ROOT)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "dist"))
    ap.add_argument("--no-wheels", action="store_true")
    ap.add_argument("--validate-only", action="store_true")
    ap.add_argument("--kernels", choices=("all", "cpu", "none"), default="all",
                    help="compiled kernels to ship (default all: CPU for this platform, CUDA PTX and CUBINs)")
    args = ap.parse_args(argv)
    tool = blender_ext()
    if not args.no_wheels:
        fetch_wheels(manifest_wheels((ROOT / "blender_manifest.toml").read_text()), ROOT / "wheels")
    src = stage(args.no_wheels)
    try:
        subprocess.run([sys.executable, str(tool), "validate", str(src)], check=True)
        if args.validate_only:
            return 0
        if args.kernels != "none":
            build_kernels(src, args.kernels)
        os.makedirs(args.out, exist_ok=True)
        cmd = [sys.executable, str(tool), "build", "--source-dir", str(src), "--output-dir", args.out]
        if not args.no_wheels:
            cmd.append("--split-platforms")
        subprocess.run(cmd, check=True)
    finally:
        shutil.rmtree(src.parent, ignore_errors=True)
    for z in sorted(Path(args.out).glob("skeleton_blobs-*.zip")):
        print(z)
    return 0


if __name__ == "__main__":
    sys.exit(main())
