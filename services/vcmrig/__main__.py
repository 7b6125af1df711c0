from vcmrig.cli import main

raise SystemExit(main())
