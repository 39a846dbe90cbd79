"""Offline analyses of the controller: grid and Monte-Carlo studies.

These call the controller directly (``agents.controller``), not the runtime.

- ``analysis.mca``  a Markov chain approximation (Kushner & Dupuis) of a
  discounted HJB equation with separable controls; value iteration.
- ``analysis.hjb``  the paper's Fig. 3: that HJB solution for two agents at
  fixed speed against the Kalman-smoother correction on the same cells.
"""
