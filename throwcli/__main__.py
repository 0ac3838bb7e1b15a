from throwcli.cli.app import main

main()
