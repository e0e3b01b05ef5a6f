"""Compilation: the persistent cache, stored (exported) programs, size buckets and compile
counting. Imports only ``jaxgng._util``."""
