"""Built-in backends of mixip, each registered through the ``mixip`` entry-point group."""
