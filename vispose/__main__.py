from vispose.cli import main

raise SystemExit(main())
