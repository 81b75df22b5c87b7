"""navq_core: the pure-Python core of navq (no ROS imports anywhere in this package).

Graphs and scenes (:mod:`navq_core.graph`, :mod:`navq_core.scene`), the embedded synthetic
world (:mod:`navq_core.synth`), encoders (:mod:`navq_core.encoders`), datasets
(:mod:`navq_core.data`), ground-truth Q-features (:mod:`navq_core.qgt`) and scoring
(:mod:`navq_core.eval`).
"""

__version__ = "0.1.0"
