"""The harness: the client-side code that drives rndf's services, and the only code that may
import their cores in-process (the `--in-process` paths). Its commands join `rndf`'s:

    rndf dataset | objects | demos | eval | eval-grasp | eval-perception | demo | bench   (cli_eval)
    rndf train | report                                                                (cli_models)
    rndf teach | tasks                                                                 (cli_tasks)
    rndf soak | results                                                                (cli_stack)
"""
