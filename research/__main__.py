"""``python -m research STUDY`` (or ``python research STUDY``): see research/README.md."""

import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a folder: the repository root makes ``research`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from research.cli import main  # noqa: E402

sys.exit(main())
