"""``retrieval`` under a name a user's own ``retrieval`` module cannot shadow: ``from gtsam_mamd.retrieval import ...``."""

import sys

from gtsam_mamd._alias import expose

sys.modules[__name__] = expose(__name__, "retrieval")
