"""Evaluation: trajectory error (evo-compatible ATE, per agent and joint), reconstruction
metrics, runtime summaries, paper-style tables with published baselines, and plots.

Modules: :mod:`.associate` (timestamp pairing as evo), :mod:`.ate`, :mod:`.recon`,
:mod:`.runtime`, :mod:`.results` (``eval.json``), :mod:`.tables`, :mod:`.plots`, :mod:`.overlap`
(ground-truth view overlap, for retrieval precision), and
:mod:`.run_eval`, which evaluates a run folder with them (``gtsam-mamd eval``): its ground truth
loaded by :mod:`.ground_truth`, computed by :mod:`.run_metrics`, written by :mod:`.run_report`.
"""
