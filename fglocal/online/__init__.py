"""Online localization: ranges one at a time (:class:`fglocal.online.tracker.RangeTracker`)."""
