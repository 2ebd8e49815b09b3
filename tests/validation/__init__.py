"""Tests of ``pipeline.validation`` (a package, so its module names do not clash with tests/cli)."""
