"""The one error type of the data contract."""


class ContractError(ValueError):
    """A file, field or topic breaks the data contract.

    The message is always one line: ``<file or topic>: <field>: <what is wrong>``.
    """

    def __init__(self, where, field, what):
        self.where = str(where)
        self.field = str(field)
        self.what = ' '.join(str(what).split())
        super().__init__(f'{self.where}: {self.field}: {self.what}' if self.field
                         else f'{self.where}: {self.what}')
