"""The honesty run: random composite scenes (``scenes``), rendered, estimated and compared
with mesh truth (``run``), and how the stated error bar holds over them (``report``)."""
