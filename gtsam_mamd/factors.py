"""``factors`` under a name a user's own ``factors`` module cannot shadow: ``from gtsam_mamd.factors import ...``."""

import sys

from gtsam_mamd._alias import expose

sys.modules[__name__] = expose(__name__, "factors")
