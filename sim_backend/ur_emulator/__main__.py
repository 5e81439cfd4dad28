"""``python -m sim_backend.ur_emulator --host 127.0.0.2 [--model ur5e]``: run an emulator
in the foreground (what ``motioncal sim ur`` and :class:`EmulatorProcess` start)."""

from __future__ import annotations

import sys

from sim_backend.ur_emulator import main

if __name__ == "__main__":
    sys.exit(main())
