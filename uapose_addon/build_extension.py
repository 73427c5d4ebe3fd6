"""Build the installable extension zip with its Python wheels (a build step; never run by the add-on).

::

    .venv/bin/python -m uapose.uapose_addon.build_extension [--out dist] [--platform linux-x64]

1. copies the extension's files (the repository minus development folders) to
   ``build/extension/uapose/``;
2. ``pip download``s binary wheels of the run-time dependencies in ``pyproject.toml`` (less ``bpy``
   and the plotting-only ``matplotlib``) for CPython 3.11 on each platform, drops ``numpy`` (Blender
   ships its own; it is resolved with the rest only so that the others fit ``numpy<2``), copies them
   to the staged ``wheels/`` and lists them with ``platforms`` in the staged ``blender_manifest.toml``;
3. runs Blender's own tool, ``blender_ext.py build`` (``--split-platforms`` for several platforms),
   then ``blender_ext.py validate`` on every zip written.

The repository's own manifest stays without wheels (the development install uses ``.venv``), and
``build/`` and ``dist/`` are git-ignored. This module is left out of the zip (manifest
``paths_exclude_pattern``).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# Blender platform -> pip --platform tags (newest first; pip takes any of them).
PLATFORM_TAGS = {
    "linux-x64": ["manylinux_2_28_x86_64", "manylinux_2_27_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64",
                  "manylinux1_x86_64", "linux_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_13_0_arm64", "macosx_14_0_arm64"],
}
EXCLUDED = {"bpy", "matplotlib", "pytest"}
"""Not downloaded: Blender itself, plotting (benchmarks/demo only), tests."""
BLENDER_PROVIDES = {"numpy"}
"""Downloaded so that pip resolves versions that fit it (numpy < 2), then dropped: Blender ships it."""
SKIP_COPY = {".git", ".venv", "build", "dist", "tests", "bench", "docs", "dev", ".ci", ".cache", ".pytest_cache",
             "runs", "out", "__pycache__"}


def blender_ext() -> Path:
    """``blender_ext.py`` of the ``bpy`` module (Blender's extension build/validate tool)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("build_extension: the bpy module is not installed (pip install bpy==5.0.1)")
    found = sorted(Path(spec.origin).parent.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not found:
        raise SystemExit(f"build_extension: blender_ext.py not found under {Path(spec.origin).parent}")
    return found[-1]


def requirements(pyproject: Path = REPO / "pyproject.toml") -> list[str]:
    """Run-time requirements to bundle; torch pinned to the version installed here (e.g. its CPU build)."""
    deps = tomllib.loads(pyproject.read_text())["project"]["dependencies"]
    out = []
    for d in deps:
        name = re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].strip()
        if name.lower() in EXCLUDED:
            continue
        if name.lower() == "torch":
            try:
                d = f"torch=={importlib.metadata.version('torch')}"
            except importlib.metadata.PackageNotFoundError:
                pass
        out.append(d)
    return out


def stage_source(dest: Path) -> None:
    if dest.exists():
        shutil.rmtree(dest)

    def ignore(folder: str, names: list[str]) -> set[str]:
        top = Path(folder).resolve() == REPO
        return {n for n in names if n == "__pycache__" or n.endswith((".pyc", ".blend1", ".egg-info"))
                or (top and n in SKIP_COPY)}

    shutil.copytree(REPO, dest, ignore=ignore)


def download_wheels(reqs: list[str], platform: str, dest: Path, extra_index: str | None) -> list[Path]:
    if platform not in PLATFORM_TAGS:
        raise SystemExit(f"build_extension: --platform {platform!r}: expected one of {sorted(PLATFORM_TAGS)}")
    dest.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--dest", str(dest), "--only-binary=:all:",
           "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311", "--abi", "abi3", "--abi", "none"]
    for tag in PLATFORM_TAGS[platform] + ["any"]:
        cmd += ["--platform", tag]
    if extra_index:
        cmd += ["--extra-index-url", extra_index]
    before = set(dest.glob("*.whl"))
    print("build_extension:", " ".join(cmd[3:8]), "...", platform, flush=True)
    subprocess.run(cmd + reqs, check=True)
    wheels = sorted(dest.glob("*.whl"))
    kept = []
    for w in wheels:
        dist = w.name.split("-")[0].lower().replace("_", "-")
        if dist in BLENDER_PROVIDES:
            w.unlink()  # numpy comes with Blender; a second copy would shadow it
        else:
            kept.append(w)
    print(f"build_extension: {len(kept)} wheels for {platform} ({len(set(kept) - before)} new)")
    return kept


def write_manifest(stage: Path, wheels: list[Path], platforms: list[str]) -> None:
    """Add ``platforms`` and ``wheels`` (top-level keys, so before the first table) to the staged manifest."""
    path = stage / "blender_manifest.toml"
    lines = path.read_text().splitlines()
    lines = [ln for ln in lines if not re.match(r"\s*(platforms|wheels)\s*=", ln)]
    first_table = next((i for i, ln in enumerate(lines) if ln.startswith("[")), len(lines))
    rel = [f'  "./wheels/{w.name}",' for w in sorted(set(wheels))]
    block = [f"platforms = [{', '.join(repr(p).replace(chr(39), chr(34)) for p in platforms)}]", "wheels = [", *rel, "]", ""]
    path.write_text("\n".join(lines[:first_table] + block + lines[first_table:]) + "\n")
    tomllib.loads(path.read_text())  # still valid TOML


def build(out: Path, platforms: list[str], work: Path, extra_index: str | None, with_wheels: bool = True) -> list[Path]:
    stage = work / "uapose"
    stage_source(stage)
    wheels: list[Path] = []
    if with_wheels:
        cache = work / "wheels"
        for p in platforms:
            wheels += download_wheels(requirements(), p, cache / p, extra_index)
        (stage / "wheels").mkdir()
        for w in set(wheels):
            shutil.copy2(w, stage / "wheels" / w.name)
        write_manifest(stage, [stage / "wheels" / w.name for w in wheels], platforms)
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.glob("*.zip"))
    tool = blender_ext()
    cmd = [sys.executable, str(tool), "build", "--source-dir", str(stage), "--output-dir", str(out)]
    if with_wheels and len(platforms) > 1:
        cmd.append("--split-platforms")
    subprocess.run(cmd, check=True)
    zips = sorted(set(out.glob("*.zip")) - before) or sorted(out.glob("*.zip"))
    for z in zips:
        subprocess.run([sys.executable, str(tool), "validate", str(z)], check=True)
        print(f"build_extension: {z} ({z.stat().st_size / 2**20:.1f} MiB) validates")
    return zips


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m uapose.uapose_addon.build_extension", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "dist", help="folder for the zip(s) (default: dist/)")
    p.add_argument("--platform", action="append", default=None, choices=sorted(PLATFORM_TAGS),
                   help="Blender platform to bundle wheels for; repeat for several (default: linux-x64)")
    p.add_argument("--work", type=Path, default=REPO / "build" / "extension",
                   help="staging folder (default: build/extension/; the wheel downloads are cached there)")
    p.add_argument("--extra-index-url", default=None,
                   help="extra package index for pip download (e.g. PyTorch's CPU wheel index)")
    p.add_argument("--no-wheels", action="store_true", help="build without wheels (Blender must already have the dependencies)")
    args = p.parse_args(argv)
    build(args.out, args.platform or ["linux-x64"], args.work, args.extra_index_url, with_wheels=not args.no_wheels)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
