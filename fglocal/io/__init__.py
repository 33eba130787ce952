"""Files in and out: the CSV readers and writers, the JSON reports and summaries, the figures."""
