"""AgileX protocol V2 over CAN (Scout, Scout Mini, Tracer, Hunter, Bunker, Ranger): DBC, codec and backend."""
