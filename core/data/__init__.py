"""The data of a block: measurement tables and their intake checks, importers
of other tools' tie points, and the adjustment problem (:class:`block.Problem`)
built from them. Builds on :mod:`..geometry`."""
