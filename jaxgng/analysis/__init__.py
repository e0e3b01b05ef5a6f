"""What a fitted map answers: nearest nodes and quantisation error, connected segments,
the walkable floor area. Imports ``jaxgng.gng``, ``jaxgng._compile`` and ``jaxgng._util`` only."""
