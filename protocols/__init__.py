"""The built-in protocol files, installed as the package data ``hazebench.protocols``.

They live at the repository's top level (``protocols/``) so that they read as the data they
are; pyproject.toml maps this folder to the package ``hazebench.protocols``.
"""
