"""Where the static model files live and how parsers find them (package://soma_drake/...)."""

from __future__ import annotations

from pathlib import Path

from pydrake.multibody.parsing import Parser

#: The repository's `models/` directory (holds package.xml of package `soma_drake`).
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
PACKAGE_NAME = "soma_drake"
UR5E_URL = f"package://{PACKAGE_NAME}/ur5e/ur5e.urdf"
TABLE_URL = f"package://{PACKAGE_NAME}/table/table.sdf"


def add_package(parser: Parser) -> Parser:
    """Registers package `soma_drake` (models/package.xml) with `parser`, once."""
    package_map = parser.package_map()
    if not package_map.Contains(PACKAGE_NAME):
        package_map.AddPackageXml(str(MODELS_DIR / "package.xml"))
    return parser
