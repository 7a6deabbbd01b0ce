"""``python -m ur3dq``: the same command line as the ``ur3dq`` script."""

from ur3dq.cli import main

if __name__ == "__main__":  # pragma: no cover - exercised through subprocess tests
    main()
