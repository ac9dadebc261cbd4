"""The PLC program's source files (``plc/``), parsed by blark (IEC 61131-3, TwinCAT 3's dialect).

Every ``.TcPOU``, ``.TcGVL``, ``.TcDUT`` (and ``.st``) file of the directory goes through
blark's parser; a syntax error is a :class:`~trusbot.errors.PlcSourceError` naming the file,
line and column. :func:`load_units` returns the parsed declarations with their bodies, in
file order, for :mod:`trusbot.st.compiler`. The files parsed are the files that ship: the ST
runtime reads them here, there is no second copy.

blark's Earley parser takes about 20 ms per line (16 s for ``plc/`` on one core), so a file's
parse is kept on disk under its content's SHA-256 and blark's version
(``$XDG_CACHE_HOME/trusbot/plc``, else ``~/.cache/trusbot/plc``): a changed file is parsed
again, an unchanged one read back (10 ms). ``make .venv/.installed`` fills the cache.

Requires the ``plc`` extra (``pip install 'trusbot[plc]'``, blark).
"""

from __future__ import annotations

import hashlib
import os
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ConfigError, PlcSourceError

__all__ = ["PLC_DIR", "SUFFIXES", "Unit", "source_files", "parse_file", "load_units"]

#: The PLC program of the robot, as it goes into TwinCAT 3 (the repository's ``plc/``).
PLC_DIR = Path(__file__).resolve().parents[3] / "plc"
#: The file forms parsed.
SUFFIXES = (".TcPOU", ".TcGVL", ".TcDUT", ".st")


@dataclass(frozen=True)
class Unit:
    """One parsed declaration: a POU, a GVL or a data type, with its body (POUs only).

    Attributes
    ----------
    path : Path
        The file it comes from.
    declaration : Any
        blark's transformed declaration (``blark.transform.FunctionBlock``, ``Program``,
        ``Function``, ``GlobalVariableDeclarations``, ``DataTypeDeclaration``).
    body : Any or None
        blark's ``StatementList`` of a POU's implementation.
    """

    path: Path
    declaration: Any
    body: Any = None


def _blark():
    try:
        import blark.parse
        import blark.transform
    except ImportError:  # pragma: no cover - the extra is installed by make test
        raise ConfigError("the PLC program's parser needs blark: pip install 'trusbot[plc]'") from None
    return blark


def source_files(directory: Path | str = PLC_DIR) -> list[Path]:
    """The PLC source files of ``directory``, sorted by name.

    Raises
    ------
    ConfigError
        The directory does not exist or holds no source file.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ConfigError(f"no PLC source directory {directory} (the ST PLC runs plc/ of trusbot's source tree)")
    files = sorted(p for p in directory.iterdir() if p.suffix in SUFFIXES and p.is_file())
    if not files:
        raise ConfigError(f"{directory} holds no PLC source file ({', '.join(SUFFIXES)})")
    return files


def _cache_path(path: Path) -> Path | None:
    """Where the parse of ``path``'s present content is kept (None: no cache directory)."""
    import blark
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    digest = hashlib.sha256(path.read_bytes() + f"|blark {blark.__version__}|{_CACHE_FORMAT}".encode())
    return Path(base) / "trusbot" / "plc" / f"{digest.hexdigest()}.pickle"


_CACHE_FORMAT = 2  # bump when what is kept of a parse changes


def parse_file(path: Path | str) -> list[Unit]:
    """Parse one source file (or read back its cached parse); its declarations with their bodies.

    Raises
    ------
    PlcSourceError
        A syntax error (file, line and column of the source file), or an XML file that holds
        no ST.
    """
    blark = _blark()
    path = Path(path)
    cache = _cache_path(path)
    if cache is not None and cache.is_file():
        try:
            with open(cache, "rb") as f:
                cached = pickle.load(f)
            return [Unit(path, d, b) for d, b in cached]
        except Exception:  # a damaged or foreign cache file: parse again
            pass
    units = _parse(blark, path)
    if cache is not None:
        try:
            cache.parent.mkdir(parents=True, exist_ok=True)
            tmp = cache.with_suffix(f".{os.getpid()}.tmp")
            with open(tmp, "wb") as f:
                pickle.dump([(u.declaration, u.body) for u in units], f)
            os.replace(tmp, cache)
        except OSError:  # no writable cache: parse every time
            pass
    return units


def _parse(blark, path: Path) -> list[Unit]:
    try:
        results = list(blark.parse.parse(path))
    except Exception as exc:  # blark raises on XML it cannot read
        raise PlcSourceError(path, f"cannot be read as TwinCAT source: {type(exc).__name__}: {exc}") from None
    if not results:
        raise PlcSourceError(path, "holds no Structured Text")
    units: list[Unit] = []
    for result in results:
        failure = result.exception
        if failure is not None:
            line, column = getattr(failure, "line", None), getattr(failure, "column", None)
            text = str(failure).strip()
            first = text.splitlines()[0] if text else type(failure).__name__
            raise PlcSourceError(path, f"syntax error: {first}", line=line if line and line > 0 else None,
                                 column=column if column and column > 0 else None)
        for item in result.transform().items:
            if isinstance(item, blark.transform.StatementList):
                if not units or units[-1].body is not None:
                    raise PlcSourceError(path, "an implementation without its declaration")
                units[-1] = Unit(path, units[-1].declaration, item)
            else:  # a POU of a plain .st file carries its body itself
                body = getattr(item, "body", None)
                units.append(Unit(path, item, body if isinstance(body, blark.transform.StatementList) else None))
    return units


def load_units(directory: Path | str = PLC_DIR) -> list[Unit]:
    """Every declaration of the PLC program in ``directory`` (see :func:`parse_file`)."""
    units: list[Unit] = []
    for path in source_files(directory):
        units.extend(parse_file(path))
    return units
