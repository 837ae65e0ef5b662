"""The ``curator`` command with the example stages registered, for tests that run it in a child
process: ``python -m support.curator_cli ARGS`` with tests/ on PYTHONPATH."""

from curator.cli import app
from support.example_stages import register

register()

if __name__ == "__main__":
    app()
