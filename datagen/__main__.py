"""``python -m datagen`` (also what ``torchrun -m datagen`` runs)."""
import sys

from .cli import main

sys.exit(main())
