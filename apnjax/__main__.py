from apnjax.cli import main

raise SystemExit(main())
