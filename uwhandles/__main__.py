from uwhandles.cli import main

raise SystemExit(main())
