from winnow_client.cli import main

raise SystemExit(main())
