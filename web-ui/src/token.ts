// The access token: taken from the address's fragment (`#token=T`, which is never sent to a
// server nor written to its logs), kept in sessionStorage (this tab only), and removed from the
// address bar at once. `tokenFromHash` is pure.

const KEY = 'msmr.token';

/** The token in a fragment like `#token=T` (also `#a=1&token=T`); undefined when absent. */
export function tokenFromHash(hash: string): string | undefined {
  const h = hash.startsWith('#') ? hash.slice(1) : hash;
  if (!h) return undefined;
  const params = new URLSearchParams(h);
  const t = params.get('token');
  return t && t.trim() ? t.trim() : undefined;
}

/** The fragment with the token taken out ('' when nothing else was in it). */
export function hashWithoutToken(hash: string): string {
  const h = hash.startsWith('#') ? hash.slice(1) : hash;
  const params = new URLSearchParams(h);
  params.delete('token');
  const rest = params.toString();
  return rest ? `#${rest}` : '';
}

export interface TokenStore {
  get(): string | undefined;
  set(token: string): void;
  clear(): void;
}

export function sessionTokenStore(storage: Storage = sessionStorage): TokenStore {
  return {
    get: () => storage.getItem(KEY) ?? undefined,
    set: (t) => storage.setItem(KEY, t),
    clear: () => storage.removeItem(KEY),
  };
}

/** Moves a token from the address bar into the store; returns the token to use, if any. */
export function adoptToken(store: TokenStore, loc: Location = location, hist: History = history): string | undefined {
  const fromHash = tokenFromHash(loc.hash);
  if (fromHash) {
    store.set(fromHash);
    hist.replaceState(hist.state, '', loc.pathname + loc.search + hashWithoutToken(loc.hash));
  }
  return store.get();
}
