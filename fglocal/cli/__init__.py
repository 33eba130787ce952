"""The command line: ``fglocal solve | simulate | sweep | plan`` (entry point :func:`fglocal.cli.main.main`)."""
