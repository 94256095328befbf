"""``python -m hyperpolicy ...`` (also what ``torchrun -m hyperpolicy distill ...`` runs)."""

import sys

from hyperpolicy.cli import main

sys.exit(main())
