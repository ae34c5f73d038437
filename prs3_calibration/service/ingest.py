# Copyright 2026 The prs3_calibration authors
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.


"""
Group commit of singular readings into a :class:`ReadingDataset`, from a writer thread.

:meth:`IngestQueue.submit` only queues a reading (microseconds, so a subscription keeps up
with thousands of readings per second); the writer thread appends everything queued since its
last write in one write and one fsync, and only then are those readings stored: counted,
visible to :meth:`IngestQueue.readings` and announced through `on_stored`. While one fsync
runs the next batch gathers, so the rate grows with the load instead of being one fsync per
reading; a short gathering window (`commit_interval`, default 10 ms) after the first reading
of a batch keeps a steady stream from paying one fsync per reading. A failed write is rolled
back by the dataset and its readings are rejected (reason
``write failed``) through `on_failed`; nothing is ever acknowledged before it is on disk.
"""

import threading
import time

#: Seconds a batch gathers after its first reading before it is written (group commit window).
DEFAULT_COMMIT_INTERVAL = 0.01


class IngestQueue:
    """
    Queue readings for `dataset` and commit them in groups from a writer thread.

    `on_stored(first_number, readings)` is called (writer thread) after each commit with the
    1-based dataset number of the first reading stored; `on_failed(readings, error)` after a
    write that was rolled back. Both must not raise. `commit_interval` (s, >= 0) is how long a
    batch gathers after its first reading.
    """

    def __init__(self, dataset, on_stored=None, on_failed=None,
                 commit_interval=DEFAULT_COMMIT_INTERVAL):
        if not commit_interval >= 0.0:
            raise ValueError(f'commit_interval must be >= 0 s, got {commit_interval!r}')
        self.commit_interval = float(commit_interval)
        self.dataset = dataset
        self.on_stored = on_stored or (lambda first, readings: None)
        self.on_failed = on_failed or (lambda readings, error: None)
        self.write_failures = 0
        self._condition = threading.Condition()
        self._dataset_lock = threading.Lock()
        self._pending = []
        self._pending_keys = set()
        self._writing = False
        self._closed = False
        self._thread = threading.Thread(target=self._run, name='dataset-writer', daemon=True)
        self._thread.start()

    def submit(self, reading):
        """Queue `reading` (StoredReading); return False, queuing nothing, for a duplicate."""
        with self._condition:
            if self._closed:
                raise RuntimeError('the ingest queue is closed')
            if reading.key in self._pending_keys or reading.key in self.dataset._keys:
                return False
            self._pending.append(reading)
            self._pending_keys.add(reading.key)
            self._condition.notify_all()
        return True

    def pending(self):
        """Return how many readings are queued or being written, not yet stored."""
        with self._condition:
            return len(self._pending_keys)

    def flush(self, timeout_sec=None):
        """Wait until everything submitted so far is committed or rejected; return whether."""
        with self._condition:
            return self._condition.wait_for(
                lambda: not self._pending_keys or not self._thread.is_alive(), timeout_sec)

    def readings(self):
        """Return a copy of what is stored: StoredReadings, in dataset order."""
        with self._dataset_lock:
            return list(self.dataset.readings)

    def stored(self):
        """Return the count of stored readings (on disk)."""
        with self._dataset_lock:
            return len(self.dataset)

    def archive(self, timeout_sec=10.0):
        """Commit what is queued, then archive the dataset (see ReadingDataset.archive)."""
        self.flush(timeout_sec)
        with self._dataset_lock:
            return self.dataset.archive()

    def close(self, timeout_sec=10.0):
        """Commit what is queued and stop the writer thread; return whether it stopped."""
        with self._condition:
            self._closed = True
            self._condition.notify_all()
        self._thread.join(timeout_sec)
        return not self._thread.is_alive()

    def _run(self):
        while True:
            with self._condition:
                self._condition.wait_for(lambda: self._pending or self._closed)
                if not self._pending:
                    return
            if self.commit_interval and not self._closed:
                time.sleep(self.commit_interval)   # let the batch gather
            with self._condition:
                batch, self._pending = self._pending, []
            self._commit(batch)

    def _commit(self, batch):
        error = None
        with self._dataset_lock:
            first = len(self.dataset) + 1
            try:
                stored = self.dataset.add_many(batch)
            except OSError as failure:
                error = failure
                self.write_failures += 1
        try:
            if error is None:
                if stored:
                    self.on_stored(first, stored)
            else:
                self.on_failed(batch, error)
        finally:
            # Only now may flush() return: the batch is stored and announced, or rejected.
            with self._condition:
                self._pending_keys.difference_update(reading.key for reading in batch)
                self._condition.notify_all()
