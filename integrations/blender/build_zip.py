"""Build the installable add-on zip: dist/maskcontrol_blender-<version>.zip (the folder
maskcontrol_blender/ at the zip's root, no caches), for Blender's Preferences > Add-ons > Install.

    python integrations/blender/build_zip.py [--out DIR]

Standard library only; the version is bl_info's (read without importing the add-on, which needs bpy).
"""

from __future__ import annotations

import argparse
import ast
import sys
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PACKAGE = HERE / "maskcontrol_blender"
FIXED_TIME = (2024, 1, 1, 0, 0, 0)  # the same files give the same zip


def bl_info(init: Path = PACKAGE / "__init__.py") -> dict:
    """The add-on's bl_info dict, read from the source."""
    tree = ast.parse(init.read_text(encoding="utf-8"))
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "bl_info" for t in node.targets):
            return ast.literal_eval(node.value)
    raise SystemExit(f"{init}: no bl_info")


def package_files(package: Path = PACKAGE) -> list[Path]:
    return sorted(
        p
        for p in package.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.suffix not in (".pyc", ".pyo")
    )


def build(out_dir: Path) -> Path:
    version = ".".join(str(v) for v in bl_info()["version"])
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"maskcontrol_blender-{version}.zip"
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in package_files():
            name = (Path(PACKAGE.name) / path.relative_to(PACKAGE)).as_posix()
            info = zipfile.ZipInfo(name, FIXED_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            archive.writestr(info, path.read_bytes())
    return target


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "dist", help="folder of the zip (default: dist/)")
    args = parser.parse_args(argv)
    print(build(args.out))  # noqa: T201 - the path of the zip is this tool's output
    return 0


if __name__ == "__main__":
    sys.exit(main())
