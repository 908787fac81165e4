"""``--scheduler``: where the pairs run (:mod:`stereo_ro.executors`)."""

from __future__ import annotations

import click

scheduler_option = click.option(
    "--scheduler", default=None, metavar="ADDRESS",
    help="Run the pairs on a Dask cluster (pip install \"stereo_ro[dask]\"): tcp://HOST:8786 (unauthenticated: "
         "a trusted network only), tls://HOST:8786 (your Dask TLS configuration) or local:N (N worker "
         "processes on this machine). Default: run.scheduler of the rig config, else $STEREO_RO_SCHEDULER, "
         "else the local pool of --jobs processes.")
