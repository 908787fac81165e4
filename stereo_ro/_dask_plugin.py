"""The Dask worker plugin of :mod:`stereo_ro.executors` (imported only with distributed installed)."""

from distributed.diagnostics.plugin import WorkerPlugin


class VersionPlugin(WorkerPlugin):
    """On every worker, now and joining later: a resource named after its stereo_ro version.

    Tasks ask for the client's version's resource (``stereo_ro-<version>``), so a worker of
    another version (or one without stereo_ro) never gets one, and a worker restarted after a
    loss gets its resource again when it rejoins.
    """

    name = "stereo_ro-version"

    async def setup(self, worker):
        from . import __version__

        await worker.set_resources(**{f"stereo_ro-{__version__}": worker.state.nthreads})
