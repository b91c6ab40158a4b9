"""The C reference implementation of docs/protocol.md (`stabplat_protocol.c`, C99) and, in
`protocol.c.build`, the host-side helper that compiles it with the machine's C compiler and
loads it through ctypes for the tests and the benchmark. Importing this package compiles
nothing."""

__all__: list[str] = []
