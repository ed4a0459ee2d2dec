"""Reverb-fed training batches: tables, feeders and numpy batch iterators.

Learners consume batches only through ``iterators.BatchIterator`` instances:
``ReverbBatchIterator`` (a Reverb table filled by ``feeder.FeederPool``) or
``InMemoryBatchIterator`` (same interface, for tests and small data). Both the
Reverb iterator and the feeders follow a restarted server to its new address
(``follow``).
"""
