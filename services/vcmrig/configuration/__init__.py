"""Named, versioned configurations of the controller and the estimators.

:mod:`~vcmrig.configuration.contents`: the document, its validation, canonical JSON, hash and
diff (pure); :mod:`~vcmrig.configuration.store`: named versions in SQLite;
:mod:`~vcmrig.configuration.live`: read back from and apply to a running stack over the request
queryables; :mod:`~vcmrig.configuration.cli`: ``vcmrig config ...``.
"""
