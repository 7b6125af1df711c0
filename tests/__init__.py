"""The test suites (a package, so that helpers are imported by one name: ``tests.support``,
``tests.api.apistack``, ...; pytest's default ``prepend`` import mode puts the checkout on
``sys.path``)."""
