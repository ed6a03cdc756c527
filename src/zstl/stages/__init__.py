"""Thin ``zstl <command>`` entry points: read params, call the library, write the outputs.

Each DVC stage in ``dvc.yaml`` runs one of these, with every path it reads or writes
passed as an argument. May import any layer; nothing imports a stage but the CLI.
"""
