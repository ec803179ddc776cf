"""``python -m placeit.cli``: the ``placeit`` command."""

from __future__ import annotations

from placeit.cli import main

if __name__ == "__main__":
    main()
