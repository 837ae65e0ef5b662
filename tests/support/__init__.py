"""Test factories and example stages: synthetic stage folders and frames, pipelines run from a dict."""
