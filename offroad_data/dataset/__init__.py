"""Dataset: a mapped drive in, scene datasets (Parquet shards) out.

In: ``build_map``'s result and the simulator's truth files where a bag has them. Out: scene
windows along the drive (``windows``, ``scenes``: features, the expert's trajectory piece and
its lattice path), their labels (``labels``: detected and true obstacle masks), written as a
dataset folder (``shards``: ``info.json``, ``stats.json``, ``data/shard-*.parquet``; a row and
its Arrow schema: ``rows``; the tensor columns, stored as HF datasets' Array3D: ``tensors``;
older format versions rewritten: ``upgrade``) by
``build`` (each bag's shards written as it finishes: ``buildcache``; bags as Ray tasks:
``rayexec``); ``inspect`` summarises and validates a dataset; ``pictures`` draws its scenes.
"""
