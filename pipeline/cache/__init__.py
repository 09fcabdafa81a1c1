"""Caches of results, one package (issue 28): `memo` is the pure interface the analysis asks
(Memo, no_memo, content_key; opens no file), `runcache` keeps results on disk keyed by content
(RunCache per run file, DiskMemo for the analysis' memo), `cachedir` stamps and prunes a cache
directory. Below the stages and the nightly job, which pass a cache in; above formats."""
