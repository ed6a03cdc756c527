"""The vocabulary that writers and readers share: names and shapes, no behaviour.

- ``keys``: the dataset's Parquet columns, array shapes and set names;
- ``modalities``: the four input modalities and the ``a-b`` keys of a pair;
- ``families``: the procedural layout families;
- ``names``: the rows, subsets and sets of evaluate's ``summary.json``.

May import nothing of zstl but ``zstl.core``.
"""
