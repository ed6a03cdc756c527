"""Thin DVC stage entry points: read a params section, call library code, write outputs."""
