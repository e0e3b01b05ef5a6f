"""What a fitted map answers: nearest nodes and quantisation error, connected segments,
the walkable floor area. Numpy on node arrays; imports ``jaxgng.gng`` and ``jaxgng._util`` only."""
