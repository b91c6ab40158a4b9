"""The evaluation harness: every estimator scored against simulator truth or real recordings.

It sits above the estimator and the simulator (protocol ← estimator ← simulator ← evaluation ←
gateway CLI; tests/test_import_direction.py holds it so): :mod:`evaluation.simulated` runs a
simulated scenario through our methods and the peers, :mod:`evaluation.recordings` scores
recorded trials against their optical truth, :mod:`evaluation.peers` wraps the open filters we
compare against (the optional ``compare`` extra), :mod:`evaluation.plot` draws a trial (the
optional ``plot`` extra) and :mod:`evaluation.cli` is ``stabplat eval``. Importing this
package imports none of them.
"""
from __future__ import annotations

__all__: list[str] = []
