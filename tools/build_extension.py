"""Build the installable extension zip: ``python tools/build_extension.py [--out-dir dist]``.

Writes ``dist/<id>-<version>.zip`` with ``blender_manifest.toml`` at the zip's root, the way
``blender --command extension build`` lays a package out, so that Blender's "Install from Disk"
(or ``bpy.ops.extensions.package_install_files``) takes it as it is. Files are chosen by the
manifest's ``[build] paths_exclude_pattern`` (a gitignore-style subset: ``/x`` anchors at the
root, a trailing ``/`` matches folders only, ``*`` and ``?`` match within one path component),
plus the exclusions Blender itself always applies. Entries carry a fixed timestamp so that the
same tree gives the same zip.
"""

from __future__ import annotations

import argparse
import fnmatch
import os
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MANIFEST = "blender_manifest.toml"
# What Blender's own builder excludes when a manifest declares no patterns.
BLENDER_DEFAULT_EXCLUDES = ["__pycache__/", ".*", "/*.zip", "*.blend[1-9]"]
REQUIRED = ("schema_version", "id", "version", "name", "tagline", "maintainer", "type",
            "blender_version_min", "license")


def read_manifest(root: Path = ROOT) -> dict:
    try:
        import tomllib  # Python 3.11+, as bundled with Blender 4.2 and later
    except ImportError:
        raise SystemExit("tools/build_extension.py needs Python 3.11 or newer") from None
    with open(root / MANIFEST, "rb") as fh:
        manifest = tomllib.load(fh)
    missing = [k for k in REQUIRED if k not in manifest]
    if missing:
        raise SystemExit(f"{MANIFEST}: missing {', '.join(missing)}")
    tagline = manifest["tagline"]
    if len(tagline) > 64 or not (tagline[-1].isalnum() or tagline[-1] in ")]}"):
        raise SystemExit(f"{MANIFEST}: tagline must be at most 64 characters, no final punctuation")
    return manifest


def _excluded(pattern: str, parts: tuple[str, ...], is_dir: bool) -> bool:
    if pattern.endswith("/") and not is_dir:
        return False
    body = pattern.rstrip("/")
    anchored = body.startswith("/") or "/" in body
    comps = body.lstrip("/").split("/")
    if anchored:
        return len(parts) == len(comps) and all(
            fnmatch.fnmatchcase(p, c) for p, c in zip(parts, comps))
    # Unanchored single names are tested at every level; the walk prunes excluded folders.
    return fnmatch.fnmatchcase(parts[-1], comps[0])


def package_files(root: Path, patterns: list[str]) -> list[Path]:
    """Files under ``root`` that the package holds, relative to ``root``, sorted."""
    def excluded(rel: Path, is_dir: bool) -> bool:
        return any(_excluded(p, rel.parts, is_dir) for p in patterns)

    files: list[Path] = []
    for folder, dirs, names in os.walk(root):
        base = Path(folder).relative_to(root)
        dirs[:] = sorted(d for d in dirs if not excluded(base / d, True))
        files += [base / n for n in sorted(names) if not excluded(base / n, False)]
    return sorted(files)


def build(out_dir: Path, root: Path = ROOT) -> Path:
    """Write the zip into ``out_dir`` and return its path."""
    manifest = read_manifest(root)
    patterns = BLENDER_DEFAULT_EXCLUDES + list(
        manifest.get("build", {}).get("paths_exclude_pattern", []))
    out_dir = Path(out_dir).resolve()
    if out_dir.is_relative_to(root) and out_dir != root:  # never pack earlier builds
        patterns.append("/" + out_dir.relative_to(root).as_posix() + "/")
    files = package_files(root, patterns)
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{manifest['id']}-{manifest['version']}.zip"
    partial = target.with_suffix(".zip.partial")
    with zipfile.ZipFile(partial, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for rel in files:
            info = zipfile.ZipInfo(rel.as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, (root / rel).read_bytes())
    os.replace(partial, target)  # never leave a half-written zip under the final name
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", type=Path, default=ROOT / "dist",
                        help="folder for the zip (default: dist/ in the repository)")
    args = parser.parse_args(argv)
    print(build(args.out_dir))
    return 0


if __name__ == "__main__":
    sys.exit(main())
