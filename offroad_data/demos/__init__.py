"""Demonstrations: scene datasets in, re-demonstrated and split datasets out.

In: datasets written by ``build``. Out: datasets whose scenes carry synthesized
demonstrations (``synth``: the planner and the behaviours avoid, cross-blocking, cross-all;
``synthio``: reading and writing them, ``offroad-data synth``) and the experiment datasets
E1-E4 of the paper's Table I, split by stretch of drive (``split``, ``offroad-data split``).
"""
