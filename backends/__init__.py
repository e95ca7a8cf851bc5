"""The built-in set backends of setreps, one module each, imported as ``setreps_backends``.

The folder is ``backends/``; ``pyproject.toml`` installs it under the import name
``setreps_backends``. They are registered through the ``setreps.backends`` entry-point group
in ``pyproject.toml``, the same way a third-party backend is, so the plugin path is the one the
project itself uses.
"""
