"""Dataset: a mapped drive in, scene datasets (Parquet shards) out.

In: ``build_map``'s result and the simulator's truth files where a bag has them. Out: scene
windows along the drive (``windows``, ``scenes``: features, the expert's trajectory piece and
its lattice path), their labels (``labels``: detected and true obstacle masks), written as a
dataset folder (``shards``: ``info.json``, ``stats.json``, ``data/shard-*.parquet``) by
``build``; ``inspect`` summarises and validates a dataset; ``pictures`` draws its scenes.
"""
