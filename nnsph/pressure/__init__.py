"""Pressure models plugged into the shared time step: WCSPH, the per-cell MLP, the U-Net, the
grid EOS and the oracle. The contract every model follows is `nnsph.pressure.base.PressureModel`;
`nnsph.pressure.factory.pressure_model` builds one by name or model file."""
