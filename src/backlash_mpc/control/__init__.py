"""Controllers: settings and result types, the standard, MIQP and compensated MPCs, and the
solver adapters behind them. Built on :mod:`backlash_mpc.plant`; may use :mod:`backlash_mpc.fast`."""
