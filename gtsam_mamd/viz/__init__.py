"""Live and recorded views of a run with rerun (``pip install 'gtsam-mamd[viz]'``).

The viewer implements the hooks of :mod:`gtsam_mamd.observe` and sits above the agent and the
server, which never import it. :mod:`.options` and :mod:`.hooks` (no rerun) are what the pipeline
and the commands call; :mod:`.logger`, :mod:`.recording`, :mod:`.entities` (the entity tree) and
:mod:`.viewer` import rerun and are loaded only when logging or viewing is asked for.
"""
