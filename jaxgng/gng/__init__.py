"""The Fast MS-DBL-GNG core (section 3): a fixed-capacity ``GNGState`` pytree, learned by jitted
pure functions.

Modules: ``config`` (``GNGConfig``), ``state``, ``initialise`` (distributed initialisation),
``batches`` (balanced multi-scale mini-batches), ``winners`` (first and second winners),
``learning`` (batch learning, update, growth), ``continuation`` (continuing a map),
``fitting`` (``fit``, ``fit_batch``), ``cameras`` (the camera axis over a device mesh),
``distributed`` (several processes). Independent of ``jaxgng.registration``.
"""
