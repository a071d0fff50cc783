"""The honesty run: random composite scenes (``scenes``), their truths (``truth``), each
rendered, estimated and compared with them (``run``), how the stated error bar holds over
them against the issue's goals (``report``), and its figure and page (``page``)."""
