// The page's routes, pure: the server serves the same index.html for every non-API path
// without a file extension, so the page picks what to show from location.pathname.

export type Route = { page: 'live' } | { page: 'sessions' } | { page: 'session'; id: string };

export function parseRoute(pathname: string): Route {
  const p = pathname.replace(/\/+$/, '') || '/';
  if (p === '/sessions') return { page: 'sessions' };
  const m = /^\/sessions\/([^/]+)$/.exec(p);
  if (m) {
    let id = m[1];
    try {
      id = decodeURIComponent(id);
    } catch {
      /* keep it as written */
    }
    return { page: 'session', id };
  }
  return { page: 'live' };
}

export function routePath(r: Route): string {
  if (r.page === 'sessions') return '/sessions';
  if (r.page === 'session') return `/sessions/${encodeURIComponent(r.id)}`;
  return '/';
}
