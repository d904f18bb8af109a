"""What the real cameras' sources share: their packages imported only when used (an optional
extra), and the device chosen by serial number."""

from __future__ import annotations

import importlib


def import_real(module: str):
    """The hardware package, or a one-line error naming the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise SystemExit(f"{module} is not installed ({e}): pip install sgtm[real]") from None


def pick_device(found: list[tuple[str, str]], serial: str | None) -> int:
    """The index of the device with this serial number among `found` ((serial, model) pairs);
    without a serial, the only device. Errors list what was found, so the fix is in the message."""
    listed = ", ".join(f"{s} ({model})" for s, model in found) or "none"
    if serial is None:
        if len(found) == 1:
            return 0
        raise SystemExit(f"{'no camera found' if not found else 'several cameras: pass --serial'}; found: {listed}")
    for i, (s, _) in enumerate(found):
        if s == serial:
            return i
    raise SystemExit(f"no camera with serial {serial}; found: {listed}")
