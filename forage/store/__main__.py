"""``python -m forage.store verify|upgrade|clean <root>``: see forage.store.cli."""
from .cli import main

if __name__ == "__main__":
    raise SystemExit(main())
