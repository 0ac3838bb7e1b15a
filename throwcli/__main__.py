from throwcli.cli import main

main()
