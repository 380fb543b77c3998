// The review page's wiring: the same bundle and token as the live page (the server serves
// index.html at /sessions and /sessions/{id}), its own DOM in place of the live page's, and
// navigation between the list and one session by history.pushState (back/forward work).
import '../styles.css';
import './review.css';
import { Api } from '../api';
import { sessionTokenStore } from '../token';
import { Banners } from '../view/banners';
import { askForToken } from '../view/tokenprompt';
import { SessionList } from './list';
import { syncedPlots } from './plots';
import { parseRoute, routePath, type Route } from './route';
import { SessionView } from './session';

function el<K extends keyof HTMLElementTagNameMap>(tag: K, cls?: string, text?: string): HTMLElementTagNameMap[K] {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

export function startReview(token: string): void {
  document.documentElement.classList.add('review-mode');
  document.getElementById('app')?.classList.add('hidden');
  const root = el('div', 'review');
  root.id = 'review';
  const top = el('header', 'review-top');
  const brand = el('a', 'brand', 'MSMR sessions');
  brand.href = '/sessions';
  brand.id = 'nav-sessions';
  const crumb = el('span', 'crumb');
  const live = el('a', 'navlink', 'Live page');
  live.href = '/';
  live.id = 'nav-live';
  top.append(brand, crumb, el('span', 'spacer'), live);
  const bannerRoot = el('div', 'banners');
  // Read out as on the live page: a failed load or a refused download is heard too.
  bannerRoot.setAttribute('aria-live', 'polite');
  const content = el('main', 'review-content');
  root.append(top, bannerRoot, content);
  document.body.prepend(root);

  const banners = new Banners(bannerRoot);
  const api = new Api(token, undefined, () => {
    sessionTokenStore().clear();
    askForToken('The server refused this token (401). Paste a valid one.');
  });
  let list: SessionList | undefined;
  let view: SessionView | undefined;

  const show = (r: Route) => {
    view?.destroy();
    view = undefined;
    list?.stop();
    for (const k of ['track', 'summary', 'events', 'detail', 'download']) banners.clear(k);
    if (r.page === 'session') {
      document.title = `MSMR review · ${r.id}`;
      crumb.textContent = `› ${r.id}`;
      view = new SessionView(api, banners, r.id, (id) => go({ page: 'session', id }));
      content.replaceChildren(view.root);
      view.mount();
    } else {
      document.title = 'MSMR sessions';
      crumb.textContent = '';
      list ??= new SessionList(api, banners, (id) => go({ page: 'session', id }));
      content.replaceChildren(list.root);
      list.start();
    }
  };
  const go = (r: Route) => {
    history.pushState(null, '', routePath(r));
    show(r);
    window.scrollTo(0, 0);
  };
  brand.addEventListener('click', (e) => {
    if (e.button !== 0 || e.ctrlKey || e.metaKey || e.shiftKey) return;
    e.preventDefault();
    go({ page: 'sessions' });
  });
  window.addEventListener('popstate', () => {
    const r = parseRoute(location.pathname);
    if (r.page === 'live') location.reload();
    else show(r);
  });
  (window as unknown as { msmrReview: unknown }).msmrReview = {
    view: () => view?.debug(),
    list: () => list,
    go,
    syncedPlots,
  };
  const r = parseRoute(location.pathname);
  show(r.page === 'live' ? { page: 'sessions' } : r);
}
