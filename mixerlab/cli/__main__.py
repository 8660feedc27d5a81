"""`python -m mixerlab.cli` is `mixerlab`."""
import sys

from mixerlab.cli import main

sys.exit(main())
