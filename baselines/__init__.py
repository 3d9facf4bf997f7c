"""hazebench's baseline models, installed as ``hazebench.baselines``.

Each file holds one method: the algorithm as pure functions of arrays, and a thin model
class registered in the ``hazebench.models`` entry-point group (pyproject.toml), the same
road a third-party model takes.
"""
