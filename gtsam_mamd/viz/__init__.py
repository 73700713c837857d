"""Live and recorded views of a run with rerun (``pip install 'gtsam-mamd[viz]'``).

:mod:`.hooks` (no rerun) is what the agent, the server and the pipeline call; :mod:`.logger`,
:mod:`.recording`, :mod:`.entities` (the entity tree) and :mod:`.viewer` import rerun and are
loaded only when logging or viewing is asked for.
"""
