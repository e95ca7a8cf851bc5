"""The built-in set backends of setreps, one module each.

They are registered through the ``setreps.backends`` entry-point group in ``pyproject.toml``,
the same way a third-party backend is, so the plugin path is the one the project itself uses.
"""
