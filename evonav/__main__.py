from evonav.cli import main

raise SystemExit(main())
