"""``python -m foam_warp SCENE ...`` is ``python -m foam_warp.run SCENE ...``."""
import sys

from .run import main

sys.exit(main())
