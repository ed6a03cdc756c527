"""Plumbing that every layer uses, and that imports nothing else of zstl.

- ``errors``: the exceptions that the CLI reports as one ``error:`` line;
- ``inputs``: the one bounded reader of files (size caps, UTF-8, strict JSON, torch files);
- ``atomic``: all-or-nothing writes of files and directories, and the output lock;
- ``progress``: progress bars on a terminal, plain lines otherwise.
"""
