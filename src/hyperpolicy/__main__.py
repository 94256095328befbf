import sys

from hyperpolicy.cli import main

sys.exit(main())
