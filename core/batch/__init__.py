"""Batch conversion of many captures (``python -m core batch``).

Each capture is one worker subprocess (``python -m core reconstruct``), so a crash, a bad capture
or a timeout fails that capture only. ``plan`` turns the command line into jobs (names, result
folders, memory estimates, what a rerun can skip), ``job`` runs one worker, ``local`` runs jobs on
this machine within a memory budget, ``ray_runner`` runs them as Ray tasks, ``summary`` writes
``batch.json`` and ``batch.md``.
"""
