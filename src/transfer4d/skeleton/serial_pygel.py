"""Run pygel3d's multi-scale local separators (MSLS) reproducibly.

Why: GEL's ``multiscale_local_separators`` starts ``std::thread::hardware_concurrency()`` worker threads that
all draw from the C library's global ``rand()`` (to sample seed vertices) and share a ``touched`` counter
without locks, so the same mesh gives a different skeleton on every call (310–320 nodes on the bear-walk
source mesh, a different bone count downstream). pygel3d exposes neither a seed nor a thread count.

How: for the duration of one call, the PLT slot through which ``libPyGEL.so`` calls
``std::thread::hardware_concurrency`` is pointed at a function returning 1 (one worker: no race), and
``srand(seed)`` fixes the ``rand()`` sequence. The slot is found from the library's ELF relocations
(pyelftools) and its load address in ``/proc/self/maps``, and is restored afterwards. Measured on the bear-walk
source mesh (29k vertices clustered to 10k): 4 calls in one process and 2 further processes gave the same
skeleton; MSLS time 2.8 s → 5.0 s (one thread instead of two).

Where this cannot work (not Linux/ELF, another pygel3d build without that PLT slot), ``serial_pygel`` logs one
warning and yields False: MSLS then runs as shipped (multi-threaded, not reproducible).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import logging
import os
import threading
from pathlib import Path

log = logging.getLogger(__name__)

__all__ = ["serial_pygel"]

_HARDWARE_CONCURRENCY = "_ZNSt6thread20hardware_concurrencyEv"  # std::thread::hardware_concurrency()
_ONE_THREAD = ctypes.CFUNCTYPE(ctypes.c_uint)(lambda: 1)  # kept alive for the process lifetime
_LOCK = threading.Lock()
_warned = False


def _library_path() -> Path:
    import pygel3d

    return Path(pygel3d.__file__).resolve().parent / "libPyGEL.so"


@functools.lru_cache(maxsize=4)
def _plt_slot_offset(library: str, symbol: str) -> int:
    """Offset (from the load base) of the relocation slot through which ``library`` calls ``symbol``."""
    from elftools.elf.elffile import ELFFile
    from elftools.elf.relocation import RelocationSection

    with open(library, "rb") as f:
        elf = ELFFile(f)
        offset = None
        symbol_ids: dict[int, set[int]] = {}  # symbol table section → indices named ``symbol``
        sections = [sec for sec in elf.iter_sections() if isinstance(sec, RelocationSection)]
        sections.sort(key=lambda sec: not sec.name.endswith(".plt"))  # calls go through .rela.plt: look there first
        for section in sections:
            link = section["sh_link"]
            if link not in symbol_ids:  # one pass over the names, then integer compares only
                table = elf.get_section(link)
                symbol_ids[link] = {i for i, sym in enumerate(table.iter_symbols()) if sym.name == symbol}
            ids = symbol_ids[link]
            offset = next((int(r["r_offset"]) for r in section.iter_relocations() if r["r_info_sym"] in ids), None)
            if offset is not None:
                break
        if offset is None:
            raise LookupError(f"{library} has no relocation for {symbol}")
        for segment in elf.iter_segments():  # a read-only (full RELRO) slot would fault when written
            if segment["p_type"] == "PT_GNU_RELRO":
                start = segment["p_vaddr"]
                if start <= offset < start + segment["p_memsz"]:
                    raise LookupError(f"{library}: the {symbol} slot is read-only (RELRO)")
    return offset


def _load_base(library: str) -> int:
    """Address at which ``library`` (already loaded) is mapped: its file-offset-0 mapping in /proc/self/maps."""
    real = os.path.realpath(library)
    with open("/proc/self/maps") as maps:
        for line in maps:
            parts = line.split(maxsplit=5)
            if len(parts) == 6 and parts[5].strip() == real and int(parts[2], 16) == 0:
                return int(parts[0].split("-")[0], 16)
    raise LookupError(f"{library} is not mapped in this process")


@contextlib.contextmanager
def serial_pygel(seed: int = 1):
    """Context in which pygel3d's MSLS runs on one thread with ``rand()`` seeded; yields whether it applies.

    seed : value given to the C library's ``srand`` on entry
    """
    global _warned
    import pygel3d.graph  # noqa: F401  (loads libPyGEL.so, so that it is mapped)

    with _LOCK:
        try:
            library = str(_library_path())
            slot = ctypes.c_void_p.from_address(_load_base(library) + _plt_slot_offset(library, _HARDWARE_CONCURRENCY))
            libc = ctypes.CDLL(None)
        except (OSError, LookupError, ValueError, ImportError) as exc:
            if not _warned:
                log.warning("local separators will not be reproducible run to run (%s)", exc)
                _warned = True
            yield False
            return
        original = slot.value
        slot.value = ctypes.cast(_ONE_THREAD, ctypes.c_void_p).value
        libc.srand(ctypes.c_uint(seed))
        try:
            yield True
        finally:
            slot.value = original
